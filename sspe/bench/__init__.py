"""Benchmarks: ``python -m sspe.bench {data,model,sampler,train} [options]``.

Speed and memory targets live here, not in timed tests. Each sub-benchmark is a module of this
package exposing ``main(argv) -> int``; it prints a table and writes JSON.
"""

SUITES = {
    "data": "sspe.bench.data",
    "model": "sspe.bench.model",
    "sampler": "sspe.bench.sampler",
    "train": "sspe.bench.train",
}
