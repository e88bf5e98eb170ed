"""Where the proposed controller's ringing on the plant family comes from: the same
robustness study (default box, seed 0) with the adaptation rates gamma_1..3 of
[controller.proposed] set to GAMMA (the paper's: 20), everything else unchanged.
Usage: python bench/ringing_gamma.py GAMMA [SAMPLES]   (prints median / p95 M_e [mm],
the ringing and diverged fractions per reference)."""

import sys

import ehss_sim.robustness as R

from ehss_rt.controllers import ControllerConfig
from ehss_rt.controllers.proposed import ProposedGains

gamma = float(sys.argv[1])
n = int(sys.argv[2]) if len(sys.argv) > 2 else 40
for k in ("gamma1", "gamma2", "gamma3"):
    ProposedGains.model_fields[k].default = gamma
ProposedGains.model_rebuild(force=True)
ControllerConfig.model_rebuild(force=True)
assert ProposedGains().gamma1 == gamma
st = R.run_study(samples=n, controllers=["proposed"],
                 references=["sim-square", "exp-sine", "sim-multisine"])  # fmt: skip
for x in st.as_dict()["summary"]:
    print(f"gamma {gamma:g} {x['reference']}: M_e {x['Me_mm']['median']:.2f} / "
          f"{x['Me_mm']['p95']:.2f} mm, rings {100 * x['ringing_frac']:.1f} %, "
          f"diverged {100 * x['diverged_frac']:.1f} %")
