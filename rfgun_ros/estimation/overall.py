"""Overall estimation (Sec. 4.2) and the whole identification pipeline.

:func:`fit_overall` fine-tunes the componentwise estimates with the closed-circuit model
(:func:`rfgun_ros.estimation.models.simulate_overall`: the return water T_1 of the model feeds
the model circuit, whose T_4 feeds the model gun), fitted to all five temperatures. The overall
simulation is the expensive part (about 1 s per simulated hour and pass, independent of the
number of parameter columns), so it runs on the first ``window_s`` seconds of the data.

:func:`identify` = circuit fit -> gun fit (with the circuit's T_v) -> overall fit, then the
fit figures (:mod:`.metrics`) on the identification and the validation data.

Pure module: no rclpy.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from rfgun_ros.errors import BagError
from rfgun_ros.estimation import componentwise as C
from rfgun_ros.estimation.dataset import Dataset
from rfgun_ros.estimation.fit import FitResult, ProgressFn, fit_output_error
from rfgun_ros.estimation.metrics import fits, noise_limited_fit
from rfgun_ros.estimation.models import batch_params, simulate_overall
from rfgun_ros.model.parameters import PlantParams

log = logging.getLogger(__name__)

OUTPUTS = ("t_g", "t_1", "t_2", "t_3", "t_4")
#: default amount of data (s, from the first data set on) used by the overall fine-tuning
DEFAULT_WINDOW_S = 3 * 3600.0


def overall_outputs(pp: dict, ds: Dataset, *, step_s: float = 0.5) -> np.ndarray:
    """Closed-circuit model on ``ds``: T_g, T_1, T_2, T_3, T_4 (P, 5, N) degC (RF input: C.rf_drive)."""
    u, tgd, var = C.rf_drive(ds)
    y0 = C.initial_outputs(ds)
    return simulate_overall(pp, u, ds.dt_s, y0=y0, step_s=step_s, t_g_detune=tgd, t_g_var=var, t_x0=y0[3])


def overall_params(datasets: Sequence[Dataset]) -> tuple[str, ...]:
    return C.CIRCUIT_PARAMS + C.gun_params(datasets)


def window(ds: Dataset, window_s: float | None) -> Dataset:
    if window_s is None or ds.duration_s <= window_s:
        return ds
    return ds.slice(0, int(round(window_s / ds.dt_s)) + 1)


def fit_overall(datasets: Sequence[Dataset], start: PlantParams, *, names: Sequence[str] | None = None,
                window_s: float | None = DEFAULT_WINDOW_S, step_s: float = 0.5,
                progress: ProgressFn | None = None, **kw) -> FitResult:
    """Sec. 4.2: fit ``names`` (default :func:`overall_params`) with the closed-circuit model to all
    five temperatures, on the first ``window_s`` seconds of data in total (from the first data set
    on; None: everything)."""
    sets, left = [], window_s
    for ds in datasets:
        if left is not None and left < C.MIN_OVERALL_S:
            break
        w = window(ds, left)
        sets.append(w)
        left = None if left is None else left - w.duration_s
    names = overall_params(datasets) if names is None else names

    def residuals(pp):
        return np.hstack([C.weighted_residuals(overall_outputs(pp, ds, step_s=step_s), ds, OUTPUTS, 0)
                          for ds in sets])
    return fit_output_error("overall", start, names, residuals, progress=progress, **kw)


def evaluate(params: PlantParams, ds: Dataset, *, step_s: float = 0.5) -> dict:
    """Simulations of the three models with ``params`` on ``ds`` and their fit figures.

    Returns {"sim": {"gun": (2, N), "circuit": (3, N), "overall": (5, N)}, "fit": {model:
    {signal: {"fit_percent", "rms_mK"}}}, "noise_limited_fit": {signal: %}, "truth_fit": ...}.
    """
    pp = batch_params(params, [], np.zeros((1, 0)))
    gun = C.gun_outputs(pp, ds, step_s=step_s)[0]
    circ = C.circuit_outputs(pp, ds)[0]
    ov = overall_outputs(pp, ds, step_s=step_s)[0]
    meas = {k: ds[k] for k in OUTPUTS}
    out = {
        "sim": {"gun": gun, "circuit": circ, "overall": ov},
        "fit": {"gun": fits(meas, {"t_g": gun[0], "t_1": gun[1]}),
                "circuit": fits(meas, {"t_2": circ[0], "t_3": circ[1], "t_4": circ[2]}),
                "overall": fits(meas, {k: ov[i] for i, k in enumerate(OUTPUTS)})},
        "noise_limited_fit": {k: noise_limited_fit(ds[k], C.sigma(ds, k)) for k in OUTPUTS},
    }
    if ds.truth_t_g is not None:
        out["truth_fit"] = {m: fits({"t_g": ds.truth_t_g}, {"t_g": s})["t_g"]
                            for m, s in (("gun", gun[0]), ("overall", ov[0]))}
    return out


@dataclass
class Identification:
    """Everything :func:`identify` found."""

    params: PlantParams
    stages: list[FitResult]
    evaluation: dict[str, dict] = field(default_factory=dict)      # data set label -> evaluate()

    def final(self, name: str) -> tuple[float, float, float, float, str]:
        """(value, stderr, ci95 low, ci95 high, stage) of the last stage that fitted ``name``."""
        for st in reversed(self.stages):
            if name in st.names:
                i = st.names.index(name)
                return (float(st.value[i]), float(st.stderr[i]), float(st.ci95_low[i]), float(st.ci95_high[i]),
                        st.stage)
        raise KeyError(name)


def identify(ident: Sequence[Dataset], start: PlantParams, *, validation: Dataset | None = None,
             overall: bool = True, window_s: float | None = DEFAULT_WINDOW_S, step_s: float = 0.5,
             progress: ProgressFn | None = None, tol: float = 1e-8) -> Identification:
    """Sec. 4.1 + 4.2 on the identification data sets; fit figures on them and on ``validation``.

    ``tol``: xtol and ftol of every least-squares stage (1e-8 is ample for noisy data; noise-free
    data, whose cost goes to 0, need ~1e-12 to reach the truth to 1e-5).
    """
    kw = {"xtol": tol, "ftol": tol}
    if not ident:
        raise BagError("identify: no identification data set given")
    stages = []
    if all(C.has_cavity_power(d) for d in ident):
        det = C.fit_detuning(ident, start)
        stages.append(det)
        start = det.params
    else:
        log.warning("identification data without the cavity power (LLRF probe): the gun part uses "
                    "P_for and the measured T_g for the detuning, which is noisy (see componentwise)")
    circ = C.fit_circuit(ident, start, progress=progress, **kw)
    gun = C.fit_gun(ident, circ.params, progress=progress, **kw)
    stages += [circ, gun]
    params = gun.params
    if overall:
        ov = fit_overall(ident, params, window_s=window_s, step_s=step_s, progress=progress, **kw)
        stages.append(ov)
        params = ov.params
    result = Identification(params, stages)
    for i, ds in enumerate(ident):
        result.evaluation[f"identification[{i}]"] = evaluate(params, ds, step_s=step_s)
    if validation is not None:
        result.evaluation["validation"] = evaluate(params, validation, step_s=step_s)
    return result
