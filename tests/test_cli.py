"""Tests of sspe.cli: user errors are exit 2 and one line, anything else keeps its traceback."""

import argparse
import errno
import linecache
from pathlib import Path

import numpy as np
import pytest
import torch

import sspe
from sspe import cli
from sspe.errors import UserError, is_user_error


def _fail(err):
    raise err


@pytest.mark.parametrize("err, line", [
    (UserError("expected --threads a positive number, got 0"), "expected --threads a positive number, got 0"),
    (FileNotFoundError("missing mask runs/m.png"), "missing mask runs/m.png"),
    (PermissionError(errno.EACCES, "Permission denied", "out/.lock"), "out/.lock: Permission denied"),
    (FileExistsError(errno.EEXIST, "File exists", "out"), "out: File exists"),
    (OSError(errno.ENOSPC, "No space left on device", "out/last.pt"), "out/last.pt: No space left on device"),
    (UserError("first line\n  second line"), "first line second line"),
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
            raise UserError("--fail: as asked")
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


def test_a_value_error_raised_by_the_projects_own_check_is_a_user_error(capsys):
    assert cli.run("prog", cli.set_threads, 0) == 2
    assert capsys.readouterr().err == f"prog: error: expected --threads a positive number of at most {cli.MAX_THREADS}, got 0\n"


@pytest.mark.parametrize("work", [
    lambda: np.linalg.inv(np.zeros((3, 3))),  # numpy's LinAlgError (a ValueError): "Singular matrix", no file named
    lambda: int("x"),  # a ValueError from inside a library
    lambda: _fail(ValueError("a plain ValueError of a test, not of the project")),
])
def test_value_errors_from_libraries_keep_their_traceback(work):
    with pytest.raises(ValueError):
        cli.run("prog", work)


def test_a_value_error_of_a_non_raise_line_of_the_project_is_a_bug():
    """``a, b = (1, 2, 3)`` in the library's code is a bug, not a user's bad input."""
    fake = str(Path(sspe.__file__).parent / "_fake_module_for_test.py")
    source = "def unpack():\n    a, b = (1, 2, 3)\n\ndef check():\n    raise ValueError('expected 2, got 3')\n"
    linecache.cache[fake] = (len(source), None, source.splitlines(True), fake)
    try:
        namespace = {}
        exec(compile(source, fake, "exec"), namespace)
        for fn, user in ((namespace["unpack"], False), (namespace["check"], True)):
            try:
                fn()
            except ValueError as err:
                assert is_user_error(err) is user
    finally:
        linecache.cache.pop(fake, None)


def test_an_os_error_without_a_file_is_a_bug_and_ctrl_c_is_one_line(capsys):
    assert not is_user_error(OSError(errno.ENOSPC, "No space left on device"))

    def interrupted():
        raise KeyboardInterrupt

    assert cli.run("prog", interrupted) == cli.EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "prog: interrupted\n"


def test_numeric_option_types_range_check_while_parsing(capsys):
    parser = argparse.ArgumentParser(prog="demo")
    parser.add_argument("--seed", type=cli.seed)
    parser.add_argument("--retries", type=cli.int_in(0))
    parser.add_argument("--timeout", type=cli.float_in(0, open_low=True))
    assert parser.parse_args(["--seed", "4294967295", "--retries", "0", "--timeout", "0.5"]).seed == 2**32 - 1
    for argv, expected in ((["--seed", "100000000000000000000"], "argument --seed: expected an integer in [0, 4294967295]"),
                           (["--seed", "-1"], "argument --seed: expected an integer in [0, 4294967295], got -1"),
                           (["--retries", "-5"], "argument --retries: expected an integer in [0, inf], got -5"),
                           (["--timeout", "-1"], "argument --timeout: expected a number in (0, inf], got -1"),
                           (["--timeout", "0"], "argument --timeout"), (["--timeout", "nan"], "argument --timeout")):
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args(argv)
        assert exit_.value.code == 2 and expected in capsys.readouterr().err
    with pytest.raises(ValueError, match="at most 1024, got 100000"):
        cli.set_threads(100000)


def test_a_value_error_of_the_project_in_a_data_loader_worker_is_a_user_error(capsys):
    class Broken(torch.utils.data.Dataset):
        def __len__(self):
            return 2

        def __getitem__(self, i):
            cli.set_threads(0)  # a check of the project raises in the worker

    def load():
        next(iter(torch.utils.data.DataLoader(Broken(), num_workers=1)))

    assert cli.run("prog", load) == 2
    assert "expected --threads a positive number" in capsys.readouterr().err


def test_sigterm_is_one_line_exit_143_after_the_clean_ups_and_the_handler_is_restored(capsys):
    """Issue 26: SIGTERM killed a command at once (no clean-up, no line; evaluate's finished work and
    the generator's workers were lost); under cli.run it unwinds like Ctrl-C, and a second SIGTERM
    does not cut the clean-up short."""
    import os
    import signal
    import time

    cleaned = []

    def work():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the signal arrives here
            cleaned.append("not reached")
        finally:
            os.kill(os.getpid(), signal.SIGTERM)  # ignored while cleaning up
            cleaned.append("cleaned")

    before = signal.getsignal(signal.SIGTERM)
    assert cli.run("prog", work) == cli.EXIT_TERMINATED == 143
    assert cleaned == ["cleaned"]
    assert capsys.readouterr().err == "prog: terminated (SIGTERM)\n"
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_worker_ignores_ctrl_c_and_ends_with_its_parent(tmp_path):
    """sspe.cli.worker_signals: a worker leaves SIGINT to its parent; a SIGKILLed parent takes it along."""
    import subprocess
    import sys
    import time

    code = ("import multiprocessing as mp, time\nfrom sspe import cli\n"
            "def work():\n    cli.worker_signals()\n    import os, signal\n    os.kill(os.getpid(), signal.SIGINT)\n"
            "    print('alive', os.getpid(), flush=True)\n    time.sleep(60)\n"
            "if __name__ == '__main__':\n    p = mp.get_context('spawn').Process(target=work)\n    p.start()\n"
            "    time.sleep(60)\n")
    script = tmp_path / "parent.py"
    script.write_text(code)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=Path(sspe.__file__).parents[1])
    try:
        line = proc.stdout.readline().split()
        assert line[0] == "alive", proc.stderr.read()  # SIGINT did not end it
        worker = int(line[1])
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 10
        while Path(f"/proc/{worker}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not Path(f"/proc/{worker}").exists() or "Z" in Path(f"/proc/{worker}/stat").read_text().split()[2]
    finally:
        proc.kill()
        proc.wait()
