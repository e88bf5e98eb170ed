"""The benchmarks behind `ehss-rt bench <kind>` (ehss_rt.cli.bench parses their
arguments): `loop` (the 1 kHz loop on the real-time simulated rig), `can` (service and
CAN rig emulator in a private network namespace), `channel` (loop lateness under host
link traffic and a flood of malformed messages), `controllers` (the arithmetic cost of
one period per law). Each prints one JSON object; none is asserted in tests.
"""
