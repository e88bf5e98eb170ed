"""The runs behind the CLI: each `ehss-rt` subcommand's work (offline studies, the
service process, the CAN rig emulator, the demo), composed from the core, drivers/ and
sim_backend/. ehss_rt.cli parses the arguments and calls these; ehss_rt.bench holds the
benchmarks. Like cli/, this package may import drivers/ and sim_backend/; the rest of
the core does not.
"""
