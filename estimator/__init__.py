"""The estimator: MAVLink HIL stream -> error-state EKF -> Rerun recording and summary.

Knows the rocket only through the link; never imports `sim` (tests/estimator/test_link.py enforces it).
In-process API: `estimator.pipeline.Estimator(EstimatorOptions(...), sinks).feed(datagram)` / `.finish()`.
Standard library only at package level (the CLI starts fast).
"""
