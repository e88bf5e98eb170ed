"""The benchmarks behind `ehss-rt bench <kind>`, one module each (ehss_rt.cli.bench parses
their arguments). Each measures its baseline in the same run and prints one JSON object;
no timing is asserted in tests.
"""
