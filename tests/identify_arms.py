"""The arms the identification is checked on, for tests/test_identify.py and
benchmarks/bench_identify.py: overrides of the default configuration that make the
virtual plant that arm, and the parameters it truly has."""

from __future__ import annotations

from rt_ctrl.config import Config

#: The Table 4.1 arm, asymmetric friction, 1 count of encoder noise.
NOISY_T41 = ["plant.friction_set=asymmetric", "plant.noise_counts=1.0"]
#: Another arm: friction scale 1.3, vs doubled, J = 0.05, b halved (and another seed).
OTHER = [
    *NOISY_T41,
    "plant.friction_scale=1.3",
    "plant.seed=7",
    "model.inertia_kgm2=0.05",
    "model.positive.vs_rad_s=0.1376",
    "model.negative.vs_rad_s=0.1634",
    "model.positive.b_nms_rad=0.0414",
    "model.negative.b_nms_rad=0.0395",
]
FRICTION_PARAMS = ("fs_nm", "fc_nm", "vs_rad_s", "b_nms_rad")


def true_params(cfg: Config) -> dict[str, dict[str, float]]:
    """The plant's per-direction friction parameters (friction scale applied to Fs, Fc)."""
    s = cfg.plant.friction_scale
    out = {}
    for d in ("positive", "negative"):
        br = getattr(cfg.model, d)
        out[d] = {
            k: getattr(br, k) * (s if k in ("fs_nm", "fc_nm") else 1.0) for k in FRICTION_PARAMS
        }
    return out
