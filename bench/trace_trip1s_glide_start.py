"""docs/recovery.md "Why the results path tripped": the glide-start prediction of trip_1s (--edge-ramp, results path) at 1030 s from the measured and from the true T_g, against the run. Run from the repo root (PYTHONPATH=.)."""
import dataclasses, numpy as np, logging
from rfgun_ros.scenario import load_scenario
from rfgun_ros.planning import planner as P
from rfgun_ros.planning.model import GlideLaw
from rfgun_ros.planning.supervised import run_supervised
orig = P.RecoveryPlanner.predict_landing
def wrapped(self, est, field, law=None):
    if isinstance(law, GlideLaw) and round(self._t_now) == 1030:
        save = self._p_for_tick
        for d in (0.0, 1.07e-3):
            x = list(est.x); x[0] += d
            e2 = dataclasses.replace(est, x=tuple(x))
            tp = self.params.detuning_coeff_per_K * (x[0] - self.t_res)
            self._p_for_tick = save / (1 + (self.params.detuning_coeff_per_K * (est.x[0] - self.t_res))**2) * (1 + tp*tp)
            pr = self.predictor; traj=[]; so = pr.step_power
            def sp(v, h, p):
                traj.append("%+.1f" % ((pr.x[0]-self.t_res)*1e3)); return so(v, h, p)
            pr.step_power = sp
            r = orig(self, e2, field, GlideLaw(law.law)); del pr.step_power
            print("T_g0 %+.2f mK (heat of tick 0 = reported) -> landing %s; predicted T_g - T_res mK:" % (d*1e3, r), " ".join(traj[:13]))
        self._p_for_tick = save
    return orig(self, est, field, law)
P.RecoveryPlanner.predict_landing = wrapped
lg = run_supervised(load_scenario("trip_1s"), edge_ramp=True).log
print("real:", " ".join("%+.1f" % ((lg.t_g_true[k]-lg.t_res[k])*1e3) for k in range(1030, 1043)))
