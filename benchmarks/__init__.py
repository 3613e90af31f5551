"""Performance benchmarks of isp-studio (not timed tests): `python -m benchmarks [--quick]`."""
