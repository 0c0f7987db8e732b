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


def coverage_arms(n: int, seed: int = 2024) -> list[list[str]]:
    """``n`` arms with known parameters, drawn around Table 4.1 (seeded: the same arms on
    every machine): per direction Fs and Fc scaled together by 0.8 .. 1.25, vs by 0.6 ..
    1.8, b by 0.5 .. 2; J 0.018 .. 0.05; encoder noise 0, 0.5 or 1 count; asymmetric.
    Each is a list of overrides of the default configuration, identified with the
    default (Table 4.1) priors."""
    import numpy as np

    rng = np.random.default_rng(seed)

    def log_uniform(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    arms = []
    base = Config()
    for i in range(n):
        noise = float(rng.choice([0.0, 0.5, 1.0]))
        over = [
            "plant.friction_set=asymmetric",
            f"plant.seed={i + 1}",
            f"plant.noise_counts={noise!r}",
            f"model.inertia_kgm2={log_uniform(0.018, 0.05):.6g}",
        ]
        for d in ("positive", "negative"):
            br = getattr(base.model, d)
            s = float(rng.uniform(0.8, 1.25))
            over += [
                f"model.{d}.fs_nm={br.fs_nm * s:.6g}",
                f"model.{d}.fc_nm={br.fc_nm * s:.6g}",
                f"model.{d}.vs_rad_s={br.vs_rad_s * float(rng.uniform(0.6, 1.8)):.6g}",
                f"model.{d}.b_nms_rad={br.b_nms_rad * log_uniform(0.5, 2.0):.6g}",
            ]
        arms.append(over)
    return arms
