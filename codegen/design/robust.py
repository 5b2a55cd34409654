"""Robust stability and disturbance suppression of the DOB design (thesis Eq. 8-13).

* The dominant mode of the VCM is ``P_hat = Ka / (M s^2 + D s + Ks)``: its
  lowest-frequency complex pole pair (or the pair nearest
  ``dominant_mode_hz``), ``w0^2 = Ks / M``, ``2 zeta w0 = D / M``.
* A change of the spring constant to ``s Ks`` moves that pair to the roots
  of ``s^2 + 2 zeta w0 s + s w0^2`` and leaves everything else (other modes,
  zeros, Ka) as it is: the perturbed plant is ``P (1 + E)`` with the
  multiplicative perturbation ``E = (w0^2 (1 - s)) / (s^2 + 2 zeta w0 s + s w0^2)``
  (Eq. 8), applied through the exact ZOH of the perturbed plant.
* ``E_in = Y D E / (1 + N X E)`` (Eq. 9) is the perturbation the inner loop
  passes to the DOB loop, whose loop gain is then ``-g N_r E_in``: robust
  stability needs ``||E_in g N_r||_inf < 1`` (Eq. 10; N_r = 1 in the thesis).
* Every perturbed closed loop on a fine sweep of s is also checked directly,
  by its eigenvalues (VCM alone and dual).
* Disturbance suppression: ``x_pd = P_hat x_dis`` (Eq. 11) and the bound
  ``||x_pd S||_inf < epsilon`` (Eq. 13) with the dual loop's S (Eq. 52).  The
  thesis states epsilon = 0.01 for its printed, unitless models, so the norm
  is reported in the model's output unit per input unit (mm/V for the
  shipped drive) and in SI.
"""
from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np

from ..numerics import decide
from ..plant import ConditionedPlant, condition
from ..spec import PlantSpec, RobustnessSpec, ZpkModel
from .blocks import DiscreteBlock
from .coprime import Coprime
from .loops import path_response, paths_ss
from .qfilter import QFilter

__all__ = ["dominant_mode", "perturbation", "perturbed_plant", "gain_perturbed_plant", "perturbed_family",
           "robust_report"]


def dominant_mode(plant: ConditionedPlant, hint_hz: float | None) -> complex:
    """The upper-half-plane pole of the dominant mode pair."""
    pairs = [p for p in plant.poles if p.imag > 0]
    if not pairs:
        raise ValueError("the plant has no complex pole pair to perturb")
    if hint_hz is None:
        return min(pairs, key=abs)
    return min(pairs, key=lambda p: abs(abs(p) - 2 * math.pi * hint_hz))


def perturbation(plant: ConditionedPlant, spec: RobustnessSpec) -> str:
    """What the sweep scales: ``spec.perturb``, with "auto" the gain for a rigid body (it has no
    spring) and the dominant mode's spring constant otherwise."""
    if spec.perturb != "auto":
        return spec.perturb
    return "gain" if plant.rigid_body else "spring"


def gain_perturbed_plant(plant: ConditionedPlant, scale: float) -> ConditionedPlant:
    """The plant with its gain scaled by ``scale`` (force constant / mass): its output matrices
    scaled, the realisation and its ZOH otherwise the same (no zeros recomputed, which a
    32-state plant could not afford)."""
    c, d, cd, dd = (np.array(x, dtype=float) * scale for x in (plant.c, plant.d, plant.cd, plant.dd))
    for x in (c, d, cd, dd):
        x.setflags(write=False)
    return dataclasses.replace(plant, gain=plant.gain * scale, c=c, d=d, cd=cd, dd=dd)


def perturbed_plant(plant: ConditionedPlant, pole: complex, ks_scale: float, output_unit_m: float) -> ConditionedPlant:
    """The plant with the dominant mode's spring constant scaled by ``ks_scale`` (its ZOH by LAPACK:
    the perturbed plants are checked against, never designed on)."""
    w0 = abs(pole)
    zeta = -pole.real / w0
    roots = np.roots([1.0, 2 * zeta * w0, ks_scale * w0 ** 2])
    new_top = roots[0] if roots[0].imag >= 0 else roots[1]
    poles = []
    for p in plant.poles:
        if abs(p - pole) <= 1e-9 * w0:
            poles.append(complex(new_top))
        elif abs(p - np.conj(pole)) <= 1e-9 * w0:
            poles.append(complex(np.conj(new_top)))
        else:
            poles.append(complex(p))
    model = ZpkModel(tuple(complex(z) for z in plant.zeros), tuple(poles), plant.gain / output_unit_m)
    return condition(PlantSpec(plant.name, model, output_unit_m, "V"), plant.fs_hz, exact_zoh=False)


def perturbed_family(plant: ConditionedPlant, spec: RobustnessSpec, output_unit_m: float,
                     points: int | None = None) -> list[tuple[float, ConditionedPlant]]:
    """The VCM as the robust sweep perturbs it (:func:`perturbation`: the dominant mode's spring
    constant, or the gain), ``(scale, plant)`` at ``points`` (default ``spec.ks_points``) scales
    over ``spec.ks_scale``."""
    pole = dominant_mode(plant, spec.dominant_mode_hz) if perturbation(plant, spec) == "spring" else None
    scales = np.linspace(spec.ks_scale[0], spec.ks_scale[1], spec.ks_points if points is None else points)
    return [(float(s), perturbed_plant(plant, pole, float(s), output_unit_m) if pole is not None
             else gain_perturbed_plant(plant, float(s))) for s in scales]


def robust_report(vcm_plant: ConditionedPlant, output_unit_m: float, cp: Coprime, q: QFilter | None,
                  vcm_block: DiscreteBlock, pzt_path: tuple[DiscreteBlock, ConditionedPlant], delay: int,
                  spec: RobustnessSpec, grid: np.ndarray) -> dict:
    """Eq. 8-13 for the VCM path, with the dual closed loop's sweep."""
    fs = vcm_plant.fs_hz
    kind = perturbation(vcm_plant, spec)
    pole = dominant_mode(vcm_plant, spec.dominant_mode_hz) if kind == "spring" else None
    z = np.exp(1j * grid / fs)
    n, x, y, d = cp.n.at(z), cp.x.at(z), cp.y.at(z), cp.d.at(z)
    p_nominal = vcm_plant.dresponse(grid)
    loop_filter = q.at(z) * cp.nr_at(z) if q is not None else np.zeros_like(z)
    worst_ein, worst_scale = 0.0, 1.0
    all_stable = True
    max_pole = 0.0
    for s, pert in perturbed_family(vcm_plant, spec, output_unit_m):
        e = pert.dresponse(grid) / p_nominal - 1.0
        e_in = y * d * e / (1.0 + n * x * e)
        norm = float(np.max(np.abs(e_in * loop_filter)))
        if norm > worst_ein:
            worst_ein, worst_scale = norm, float(s)
        for paths in ([(vcm_block, pert)], [(vcm_block, pert), pzt_path]):
            cl = ct.feedback(paths_ss(paths, delay), 1)
            radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(cl.A)))))
            all_stable &= decide(f"robustness: {'Ks' if pole is not None else 'gain'} scaled by {s:.6g}, "
                                 f"{'VCM' if len(paths) == 1 else 'dual'} loop's largest "
                                 "closed-loop pole radius against 1", "controller.robust.robustness.ks_scale",
                                 radius, 1.0, above=False)
            max_pole = max(max_pole, radius)
    # Eq. 11-13 with the nominal dual loop's sensitivity: P_hat the dominant mode, or for a rigid
    # body its rigid-body term k / s^m
    s_jw = 1j * grid
    if pole is not None:
        w0 = abs(pole)
        zeta = -pole.real / w0
        p_hat = vcm_plant.dc_gain * w0 ** 2 / (s_jw ** 2 + 2 * zeta * w0 * s_jw + w0 ** 2)
    else:
        w0, zeta = 0.0, 0.0
        p_hat = vcm_plant.rigid_gain / s_jw ** vcm_plant.rigid_body
    loop = path_response((vcm_block, vcm_plant), delay, grid) + path_response(pzt_path, delay, grid)
    sens = 1.0 / (1.0 + loop)
    dist_si = float(np.max(np.abs(p_hat * sens)))
    return {
        "perturbed": "spring constant of the dominant mode" if pole is not None else "plant gain",
        "ks_scale": [float(spec.ks_scale[0]), float(spec.ks_scale[1])],
        "ks_points": spec.ks_points,
        "dominant_mode_hz": w0 / (2 * math.pi),
        "dominant_mode_damping": zeta,
        "all_stable": bool(all_stable),
        "max_closed_loop_pole": max_pole,
        "hinf_Ein_g": worst_ein,
        "hinf_Ein_g_at_ks_scale": worst_scale,
        "disturbance_norm": dist_si / output_unit_m,
        "disturbance_norm_si": dist_si,
        "disturbance_eps": spec.epsilon,
    }
