"""terrajax benchmark suite: ``python -m benchmarks run [--quick] [--out results.json]``.

Every figure is measured side by side with its baseline in the same process
(interleaved repeats), reported as a median with its spread, with the device
named. See benchmarks/README.md.
"""
