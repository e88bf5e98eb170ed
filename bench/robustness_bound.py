"""Which diverging runs of a robustness study no law could have tracked: the plant's
steady piston speed at full valve opening against the run's largest load, after the
leakage at that load pressure (eq. (2)-(3) with v' = 0), below the reference's peak
speed. Usage: python bench/robustness_bound.py out/robustness/runs.json (default box,
seed 0, as `ehss-rt robustness` ran it)."""

import json
import math
import sys

from ehss_sim.robustness import draw_samples, load_box

from ehss_rt.model import HydraulicParams

P=HydraulicParams()
with open(sys.argv[1] if len(sys.argv) > 1 else 'out/robustness/runs.json') as fh:
    rows = json.load(fh)
n = 1 + max(r['sample'] for r in rows)
S={s.index:s for s in draw_samples(load_box(),n,0)}  # the default box, seed 0, as the study
vref={'sim-multisine':0.05,'exp-sine':2*math.pi*0.005,'sim-square':35/16*0.01/0.4,'exp-square':35/16*0.01/0.4,'exp-multisine':0.005*0.1*math.pi+0.004*0.25*math.pi+0.003*0.45*math.pi}
def vavail(s):
    """Steady piston speed the valve can give at full opening against the largest load
    of the run, after the leakage at that load pressure (eq. (2)-(3), v' = 0)."""
    pl = s.overlay['plant']
    d = s.overlay['disturbance']
    F=500+d['F_amp']+max(d['steps'][0]['dF'],0)+pl['Fc']
    PL=min(F/P.A, pl['Ps'])
    q=P.Cd*P.w*pl['Ksv']*10*math.sqrt(max(pl['Ps']-PL,0)/P.rho) - pl['Ctl']*PL
    return q/P.A
print("| controller | reference | diverged runs | of which below the bound | plants below it |")
print('|---|---|---|---|---|')
for ctrl in ('pid-tuned','dsc-tuned','nn-tuned','proposed','proposed-tuned'):
  for ref in vref:
    rs=[r for r in rows if r['controller']==ctrl and r['reference']==ref]
    lim={r['sample'] for r in rs if vavail(S[r['sample']])<vref[ref]}
    div=[r for r in rs if r['diverged']]
    print(f"| {ctrl} | {ref} | {len(div)} | {sum(r['sample'] in lim for r in div)} | {len(lim)} |")
