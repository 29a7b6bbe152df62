"""Benchmarks: ``python -m sspe.bench {data,model,sampler,train} [options]``.

Speed and memory targets live here, not in timed tests. Each sub-benchmark is a module of this
package exposing ``main(argv) -> int``; it prints a table and writes JSON.
"""

def claim_result(path, inputs: dict | None = None):
    """The benchmark's ``--out`` claimed before it runs (:func:`sspe.rundir.claim_output`: not an
    input, one writer, writable); a context manager, doing nothing for None."""
    import contextlib

    from sspe.rundir import claim_output

    return contextlib.nullcontext() if path is None else claim_output(path, inputs)


def write_result(path, result: dict) -> None:
    """Write a benchmark's result JSON to ``path`` (atomically, its folder made) and say so."""
    from pathlib import Path

    from sspe.provenance import atomic_write_json

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, result, indent=2)
    print(f"wrote {path}")


SUITES = {
    "data": "sspe.bench.data",
    "model": "sspe.bench.model",
    "sampler": "sspe.bench.sampler",
    "train": "sspe.bench.train",
}
