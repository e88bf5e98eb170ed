"""Shared test settings.

A test that cannot run here must say exactly why: use `pytest.skip(reason)` with the
missing piece named (e.g. "no vcan0: AF_CAN not supported by this kernel"). The CI
script prints the skip summary (-ra) and never counts a skip as a pass.
"""
