"""Tests of sspe.cli: user errors are exit 2 and one line, anything else keeps its traceback."""

import errno

import pytest
import torch

from sspe import cli


def _fail(err):
    raise err


@pytest.mark.parametrize("err, line", [
    (ValueError("expected --threads a positive number, got 0"), "expected --threads a positive number, got 0"),
    (FileNotFoundError("missing mask runs/m.png"), "missing mask runs/m.png"),
    (PermissionError(errno.EACCES, "Permission denied", "out/.lock"), "out/.lock: Permission denied"),
    (FileExistsError(errno.EEXIST, "File exists", "out"), "out: File exists"),
    (OSError(errno.ENOSPC, "No space left on device", "out/last.pt"), "out/last.pt: No space left on device"),
    (ValueError("first line\n  second line"), "first line second line"),
])
def test_user_errors_are_exit_2_with_one_line(err, line, capsys):
    assert cli.run("prog", _fail, err) == cli.EXIT_USER_ERROR == 2
    assert capsys.readouterr().err == f"prog: error: {line}\n"


@pytest.mark.parametrize("err", [TypeError("bug"), KeyError("bug"), RuntimeError("bug"), OSError("no file")])
def test_other_errors_keep_their_traceback(err):
    with pytest.raises(type(err)):
        cli.run("prog", _fail, err)


def test_an_error_of_a_data_loader_worker_is_reduced_to_its_message(capsys):
    class Broken(torch.utils.data.Dataset):
        def __len__(self):
            return 2

        def __getitem__(self, i):
            raise FileNotFoundError("missing mask data/x/mask_visib/000000_000000.png")

    def load():
        next(iter(torch.utils.data.DataLoader(Broken(), num_workers=1)))

    assert cli.run("prog", load) == 2
    assert capsys.readouterr().err == "prog: error: missing mask data/x/mask_visib/000000_000000.png\n"


def test_the_return_value_is_the_exit_status():
    assert cli.run("prog", lambda: None) == 0 and cli.run("prog", lambda: 3) == 3


def test_main_parses_runs_under_the_parsers_prog_and_restores_threads(capsys):
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sspe.demo")
    parser.add_argument("--threads", type=int)
    parser.add_argument("--fail", action="store_true")
    seen = []

    def work(args, argv):
        seen.append(list(argv))
        cli.set_threads(args.threads)
        if args.fail:
            raise ValueError("--fail: as asked")
        return 0

    before = torch.get_num_threads()
    other = 1 if before != 1 else 2
    assert cli.main(parser, work, ["--threads", str(other)]) == 0
    assert seen == [["--threads", str(other)]] and torch.get_num_threads() == before
    assert cli.main(parser, work, ["--threads", str(other), "--fail"]) == 2
    assert torch.get_num_threads() == before
    assert capsys.readouterr().err == "python -m sspe.demo: error: --fail: as asked\n"
    with pytest.raises(SystemExit) as exit_:  # argparse's own errors: the same prog, the same status
        cli.main(parser, work, ["--nope"])
    assert exit_.value.code == 2 and "python -m sspe.demo: error:" in capsys.readouterr().err
