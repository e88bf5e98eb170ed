"""Commissioning by identification (`ehss-rt identify`): excite the axis safely through
the service's loop, record it, fit the paper's model (eq. (1)-(5)), write ``[nominal]``.

- excitation: the experiment's design (multisine on the valve command, ramped) and the
  check that refuses, before start, a design that would leave the stroke or a limit;
- experiment: runs the `sysid` controller (ehss_rt.controllers.sysid) in a Service on
  the configured rig and records the telemetry at the loop rate;
- fit: equation-error start, output-error refinement (scipy.optimize.least_squares),
  intervals, validation; needs the ``commission`` extra (scipy);
- output: the identified model as ``[nominal]`` / ``[plant]`` TOML (tomli-w).
"""
