"""The runs behind the CLI: subcommand X's work is ehss_rt/apps/X.py (offline studies, the
service process, the CAN rig emulator, the demo, commissioning, gain bounds), composed
from the core, drivers/ and sim_backend/. ehss_rt.cli declares the arguments and calls
these; ehss_rt.bench holds the benchmarks. Like cli/, this package may import drivers/
and sim_backend/; the rest of the core does not.
"""
