"""The descriptor's heading threshold on the mixed grid's robots (a scratch measurement kept with
its result in benchmarks/RESULTS.md): first-episode success per task over the 3 seeds of a bench
folder's mixed grid, 100 robots per task and seed, for one ``heading_z`` and number of standing
steps.

    python benchmarks/descriptor_heading_z.py HEADING_Z ROBOT [STAND_STEPS] [BENCH_DIR]
"""

import sys, numpy as np
from pathlib import Path
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.config import load_config
import bullet_transfer.adapt.online as O
hz=float(sys.argv[1]); robot=sys.argv[2]; steps=int(sys.argv[3]) if len(sys.argv)>3 else 2
bench=sys.argv[4] if len(sys.argv)>4 else '/work/runs/bench_desc'
cfg=load_config("mixed_extended"); tot=[]
for s in (0,1,2):
    folder=Path(bench)/'grids'/'mixed'/'separate'/f'seed_{s}'
    model,_,seed=load_seed(folder); est,_=load_estimator(folder/'estimator.pt')
    res=O.evaluate_online(model,cfg,est,cfg.profile(robot),100,seed,carry=False,calibrate=True,heading_from_start=True,stand_steps=steps,stand_z=1.0,heading_z=hz,noise_prior_weight=10.0,noise_differential=False)
    tot.append(res.first.mean(1))
print('heading_z',hz,'stand',steps,robot,np.round(np.mean(tot,0),3), round(float(np.mean(tot)),3))
