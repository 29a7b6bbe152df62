"""Every command line, one class of failure at a time (issue 26): numeric options range-checked while
parsing, outputs that are inputs refused, outputs held by another process refused, a benchmark still
being written refused, a signal ending a command with one line and its previous output intact.

The commands are listed in :data:`COMMANDS`; a test checks that the list holds every ``main`` of the
package, so that a new command is held to the same rules. Each test calls the commands in this
process (a lock held here is held against them: ``flock`` locks belong to an open file).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from sspe import cli
from sspe.rundir import lock_folder, lock_output

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "book" / "models" / "holepuncher_SSPE-ours.pt"  # read-only: tests copy it before any --out
OBJECT = "holepuncher"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"_script_{name}", REPO / "data_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _main(module: str):
    return importlib.import_module(module).main


#: Every command line: its name on the command line and its ``main(argv)``.
COMMANDS = {
    "sspe.train": _main("sspe.train"),
    "sspe.evaluate": _main("sspe.evaluate"),
    "sspe.export": _main("sspe.export"),
    "sspe.predict": _main("sspe.predict"),
    "sspe.experiments": _main("sspe.experiments.__main__"),
    "sspe.experiments.e2e_limits": _main("sspe.experiments.e2e_limits"),
    "sspe.experiments.e2e_features": _main("sspe.experiments.e2e_features"),
    "sspe.experiments.field_stats": _main("sspe.experiments.field_stats"),
    "sspe.experiments.visibility": _main("sspe.experiments.visibility"),
    "sspe.experiments.check": _main("sspe.experiments.check"),
    "sspe.bench data": _main("sspe.bench.data"),
    "sspe.bench model": _main("sspe.bench.model"),
    "sspe.bench sampler": _main("sspe.bench.sampler"),
    "sspe.bench train": _main("sspe.bench.train"),
    "download_bop.py": _main("sspe.data.download"),
    "make_synthetic.py": _script("make_synthetic").main,
}


def test_the_list_holds_every_command():
    mains = set()
    for path in [*sorted((REPO / "sspe").rglob("*.py")), *sorted((REPO / "data_scripts").glob("*.py"))]:
        tree = ast.parse(path.read_text())
        if any(isinstance(node, ast.FunctionDef) and node.name == "main" for node in tree.body):
            mains.add(path.relative_to(REPO).as_posix())
    listed = {f"{m.__module__.replace('.', '/')}.py" for m in COMMANDS.values() if not m.__module__.startswith("_script_")}
    listed |= {"data_scripts/make_synthetic.py"}
    assert mains - listed == {"sspe/cli.py", "sspe/bench/__main__.py"}  # the error path and the dispatcher


# ----------------------------------------------------------------------------- numeric options
class _Parsed(Exception):
    pass


def _parser(main, monkeypatch):
    """The ``argparse`` parser that ``main`` builds (caught as it starts parsing)."""
    import argparse

    caught = {}

    def catch(self, args=None, namespace=None):
        caught["parser"] = self
        raise _Parsed

    with monkeypatch.context() as m:
        m.setattr(argparse.ArgumentParser, "parse_args", catch)
        with pytest.raises(_Parsed):
            main([])
    return caught["parser"]


def _out_of_range(kind) -> list[str]:
    """Values ``kind`` (an :func:`sspe.cli.int_in` / :func:`~sspe.cli.float_in` type) must refuse."""
    low, high = getattr(kind, "low", None), getattr(kind, "high", None)
    values = ["nan", "1e400"] if kind.__name__ == "number" else ["1.5"]
    if low is not None:
        values.append(str(low - 1))
    if high is not None:
        values.append(str(high + 1))
    return values


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_numeric_option_is_range_checked_while_parsing(name, monkeypatch, capsys):
    """Issue 26 ("--seed 100000000000000000000: Overflow when unpacking long long", "--threads has no
    upper bound", "--retries -5 accepted"), as a class: no option of any command is a bare int or
    float, and each refuses values out of its range with argparse's one line naming it (exit 2)."""
    parser = _parser(COMMANDS[name], monkeypatch)
    numeric = [a for a in parser._actions if a.type is not None and a.option_strings
               and a.type not in (str, Path) and getattr(a.type, "__name__", "") in ("integer", "number", "seed", "int", "float")]
    assert not [a.option_strings for a in numeric if a.type in (int, float)], "options without a range"
    for action in numeric:
        option = action.option_strings[-1]
        values = ["100000000000000000000", "-1"] if action.type is cli.seed else _out_of_range(action.type)
        for value in values:
            with pytest.raises(SystemExit) as exit_:
                parser.parse_args([option, value])
            err = capsys.readouterr().err.strip().splitlines()[-1]
            assert exit_.value.code == 2 and option in err and "expected" in err, (option, value, err)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    """A copy of the shipped model (a command that wrongly wrote its --out there destroys only it)."""
    return Path(shutil.copy(MODEL, tmp_path_factory.mktemp("model") / MODEL.name))


@pytest.fixture(scope="module")
def image(synth_root):
    """A test image of the tiny benchmark, its camera file and its folder."""
    from sspe.data.bop import BopDataset

    ds = BopDataset(synth_root, "test_lmo", obj_id=OBJECT)
    s = ds.samples[0]
    return ds.image_path(s.scene_id, s.im_id), ds.split_dir / f"{s.scene_id:06d}" / "scene_camera.json"


@pytest.fixture
def archives(tmp_path) -> Path:
    """A --from-dir of the archives download_bop.py needs for lm (valid zips)."""
    from sspe.data.download import select_archives

    folder = tmp_path / "archives"
    folder.mkdir()
    for a in select_archives("lm"):
        with zipfile.ZipFile(folder / a.name, "w") as zf:
            zf.writestr("lm/x.txt" if "base" in a.name else "models/x.txt", b"x")
    return folder


def _state(path: Path) -> dict | None:
    """Every file under ``path`` (or the file) with its bytes, but for the keypoint caches that any
    reader of a dataset may add: what a refused command must not change. None: no such path."""
    if not path.exists():
        return None
    if path.is_file():
        return {path.name: path.read_bytes()}
    return {p.relative_to(path).as_posix(): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file() and not p.name.startswith("keypoints_obj_")}


def _refused(command: str, argv: list, capsys, *needles: str) -> str:
    code = COMMANDS[command]([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == 2, (command, argv, err)
    assert len(lines) == 1 and "Traceback" not in err and ": error: " in lines[0], err
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])
    return lines[0]


def _train(data, out) -> list:
    return ["--preset", "tiny", "--variant", "SSPE-ours", "--object", OBJECT, "--data", data, "--out", out,
            "--threads", "1"]


def _evaluate(model, data, out, *more) -> list:
    return ["--checkpoint", model, "--data", data, "--split", "test_lmo", "--out", out, "--threads", "1",
            "--device", "cpu", *more]


def _predict(model, image, camera, *more) -> list:
    return ["--checkpoint", model, "--image", image, "--camera", camera, "--threads", "1", "--device", "cpu",
            "--no-progress", *more]


def _study(data, out, work) -> list:
    return ["heads", "--data", data, "--out", out, "--work", work, "--quick", "--no-progress",
            "--test-splits", "test_lmo"]


# ----------------------------------------------------------------------------- outputs that are inputs
def test_no_command_writes_over_its_input(synth_root, model, image, archives, tmp_path, capsys):
    """Issue 26: an --out (or --overlay, --work, --bop-csv) that is an input, lies in an input folder
    or in another command's folder is refused by every command that writes, with one line; the
    input is left as it was. (sspe.export's and sspe.evaluate's --out: their own test files.)"""
    img, camera = image
    run = tmp_path / "run"  # a training run's folder
    run.mkdir()
    (run / "run.json").write_text("{}")
    images = tmp_path / "images"
    images.mkdir()
    shutil.copy(img, images / "000000.png")
    bop = tmp_path / "bop"  # a dataset that no command of ours made
    (bop / "models").mkdir(parents=True)
    (bop / "models" / "models_info.json").write_text("{}")
    inputs = [synth_root, model, images, run, bop]
    before = {p: _state(p) for p in inputs}
    cases = [
        ("sspe.train", _train(synth_root, synth_root), ["--out", "--data"]),
        ("sspe.train", _train(synth_root, synth_root / "runs" / "x"), ["inside the --data folder"]),
        ("sspe.train", _train(synth_root, run / "inner"), ["a training run"]),
        ("sspe.train", _train(synth_root, bop), ["--out", "is a BOP dataset"]),
        ("make_synthetic.py", ["--out", bop, "--no-progress"], ["--out", "files that the generator did not write"]),
        ("sspe.evaluate", _evaluate(model, synth_root, tmp_path / "r.json", "--bop-csv", tmp_path / "r.json"),
         ["--bop-csv", "--out input"]),
        ("sspe.predict", _predict(model, img, camera, "--out", model), ["--out", "--checkpoint input"]),
        ("sspe.predict", _predict(model, img, camera, "--overlay", img), ["--overlay", "--image input"]),
        ("sspe.predict", _predict(model, images, camera, "--overlay", images), ["--overlay", "--image input"]),
        ("sspe.predict", _predict(model, images, camera, "--overlay", images / "drawn"), ["inside the --image folder"]),
        ("sspe.experiments", _study(synth_root, tmp_path / "res", synth_root / "work"), ["--work", "inside the --data"]),
        ("sspe.experiments", _study(synth_root, synth_root, tmp_path / "work"), ["--out", "--data input"]),
        ("sspe.experiments.e2e_limits", ["--model", model, "--data", synth_root, "--out", model, "--threads", "1"],
         ["--out", "--model input"]),
        ("sspe.experiments.e2e_features", ["--model", f"SSPE-r={model}", "--model", f"SSPE-ours={model}",
                                           "--data", synth_root, "--out", tmp_path / "res", "--work", run / "w"],
         ["--work", "a training run"]),
        ("sspe.experiments.field_stats", ["--model", model, "--data", synth_root, "--out", model, "--threads", "1"],
         ["--out", "--model input"]),
        ("sspe.bench train", ["--data", synth_root, "--out", synth_root / "bench.json", "--quick"], ["inside the --data"]),
        ("sspe.bench sampler", ["--quick", "--out", run / "bench.json"], ["a training run"]),
        ("make_synthetic.py", ["--out", run / "synth", "--no-progress"], ["a training run"]),
        ("download_bop.py", ["lm", "--out", synth_root, "--from-dir", archives, "--no-progress"],
         ["a generated dataset"]),
    ]
    for command, argv, needles in cases:
        _refused(command, argv, capsys, *needles)
    assert {p: _state(p) for p in inputs} == before


# ----------------------------------------------------------------------------- one writer per output
def test_no_command_writes_an_output_that_another_process_holds(synth_root, model, image, archives, tmp_path, capsys):
    """Issue 26 (two exports into one --out both exited 0): one lock discipline for every command
    that writes a file or a folder; a held output is refused with one line naming the holder, and
    nothing of it is written."""
    img, camera = image
    results = tmp_path / "results"  # visibility's input
    results.mkdir()
    held = {  # output -> (command, argv, how it is locked)
        tmp_path / "train": ("sspe.train", _train(synth_root, tmp_path / "train"), lock_folder),
        tmp_path / "e.json": ("sspe.evaluate", _evaluate(model, synth_root, tmp_path / "e.json"), lock_output),
        tmp_path / "e.csv": ("sspe.evaluate", _evaluate(model, synth_root, tmp_path / "e2.json", "--bop-csv",
                                                        tmp_path / "e.csv"), lock_output),
        tmp_path / "p.json": ("sspe.predict", _predict(model, img, camera, "--out", tmp_path / "p.json"), lock_output),
        tmp_path / "p.png": ("sspe.predict", _predict(model, img, camera, "--overlay", tmp_path / "p.png"), lock_output),
        tmp_path / "res": ("sspe.experiments", _study(synth_root, tmp_path / "res", tmp_path / "w1"), lock_folder),
        tmp_path / "w2": ("sspe.experiments", _study(synth_root, tmp_path / "res2", tmp_path / "w2"), lock_folder),
        tmp_path / "l.json": ("sspe.experiments.e2e_limits", ["--model", model, "--data", synth_root, "--out",
                                                               tmp_path / "l.json"], lock_output),
        tmp_path / "w3": ("sspe.experiments.e2e_features", ["--model", f"SSPE-r={model}", "--model", f"SSPE-ours={model}",
                                                             "--data", synth_root, "--out", tmp_path / "res3", "--work",
                                                             tmp_path / "w3"], lock_folder),
        tmp_path / "v.json": ("sspe.experiments.visibility", ["--results", results, "--out", tmp_path / "v.json"],
                              lock_output),
        tmp_path / "f.json": ("sspe.experiments.field_stats", ["--model", model, "--data", synth_root, "--out",
                                                               tmp_path / "f.json"], lock_output),
        tmp_path / "bd.json": ("sspe.bench data", ["--out", tmp_path / "bd.json"], lock_output),
        tmp_path / "bm.json": ("sspe.bench model", ["--quick", "--out", tmp_path / "bm.json"], lock_output),
        tmp_path / "bs.json": ("sspe.bench sampler", ["--quick", "--out", tmp_path / "bs.json"], lock_output),
        tmp_path / "bt.json": ("sspe.bench train", ["--data", synth_root, "--quick", "--out", tmp_path / "bt.json"],
                               lock_output),
        tmp_path / "synth": ("make_synthetic.py", ["--out", tmp_path / "synth", "--no-progress"], lock_folder),
        tmp_path / "bop" / "lm": ("download_bop.py", ["lm", "--out", tmp_path / "bop", "--from-dir", archives,
                                                      "--no-progress"], lock_folder),
    }
    for output, (command, argv, lock) in held.items():
        with lock(output):
            before = _state(output)  # a held folder holds its .lock; a held file does not exist yet
            _refused(command, argv, capsys, "in use by process", str(os.getpid()))
            assert _state(output) == before, command


def test_a_download_of_an_archive_is_one_at_a_time(tmp_path, capsys, monkeypatch):
    """The downloader locks each archive it downloads (two downloads of one .part would mix)."""
    from sspe.data import download

    def no_network(*args, **kwargs):
        raise AssertionError("downloaded although the archive is held")

    monkeypatch.setattr(download, "download_file", no_network)
    archive = tmp_path / "data" / "archives" / download.select_archives("lm")[0].name
    with lock_output(archive):
        _refused("download_bop.py", ["lm", "--out", tmp_path / "data", "--no-progress"], capsys,
                 "in use by process", archive.name)


# ----------------------------------------------------------------------------- a benchmark still being written
@pytest.fixture
def unfinished(synth_root, tmp_path) -> Path:
    """A copy of the tiny benchmark whose generation did not finish (no .complete)."""
    root = Path(shutil.copytree(synth_root, tmp_path / "synth", ignore=shutil.ignore_patterns(".lock")))
    (root / ".complete").unlink()
    return root


def _readers(data, model, tmp_path) -> dict:
    return {
        "sspe.train": _train(data, tmp_path / "run"),
        "sspe.evaluate": _evaluate(model, data, tmp_path / "e.json"),
        "sspe.experiments": _study(data, tmp_path / "res", tmp_path / "work"),
        "sspe.experiments.e2e_limits": ["--model", model, "--data", data, "--out", tmp_path / "l.json"],
        "sspe.experiments.field_stats": ["--model", model, "--data", data, "--out", tmp_path / "f.json"],
        "sspe.bench train": ["--data", data, "--quick", "--threads", "1", "--presets", "tiny"],
    }


def test_a_benchmark_still_being_generated_is_refused(unfinished, model, tmp_path, capsys):
    """Issue 26: train, evaluate and the studies read a benchmark that make_synthetic.py was still
    writing (its lock held) or had left unfinished (no .complete); now one line each, exit 2."""
    for command, argv in _readers(unfinished, model, tmp_path).items():
        _refused(command, argv, capsys, f"dataset {unfinished} is an unfinished synthetic benchmark",
                 f"make_synthetic.py --out {unfinished} --preset tiny --seed 0")
    (unfinished / ".complete").write_text("{}")
    with lock_folder(unfinished):  # as the generator holds it
        for command, argv in _readers(unfinished, model, tmp_path).items():
            _refused(command, argv, capsys, f"dataset {unfinished} is still being written by process {os.getpid()}")
    assert not (tmp_path / "run").exists() and not (tmp_path / "e.json").exists()


# ----------------------------------------------------------------------------- signals
@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="waits on /proc")
def test_sigterm_ends_an_evaluation_with_one_line_and_the_previous_results_intact(synth_root, model, tmp_path):
    """Issue 26: SIGTERM killed sspe.evaluate without a line; now it ends with one, exit 143, and the
    previous results file is as it was, no temporary left beside it."""
    out = tmp_path / "res" / "r.json"
    out.parent.mkdir()
    out.write_text('{"previous": true}')
    argv = [str(a) for a in _evaluate(model, synth_root, out)]
    proc = subprocess.Popen([sys.executable, "-m", "sspe.evaluate", *argv], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out.parent / ".r.json.lock").exists() and time.monotonic() < deadline:
            time.sleep(0.02)  # the output is claimed: the evaluation runs
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == cli.EXIT_TERMINATED, err
    assert err.strip().splitlines()[-1] == "python -m sspe.evaluate: terminated (SIGTERM)" and "Traceback" not in err
    assert json.loads(out.read_text()) == {"previous": True}
    assert sorted(p.name for p in out.parent.iterdir()) == [".r.json.lock", "r.json"]
