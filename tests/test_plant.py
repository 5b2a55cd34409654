"""Plant conditioning: the realisation matches the printed model, in every form."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from codegen import config
from codegen.plant import condition, model_poles_zeros, model_response
from codegen.spec import ModalModel, Mode, PlantSpec, SsModel, TfModel, ZpkModel

# Thesis §6.3, as printed.
VCM4 = TfModel((6.296e-14, 4.288e-11), (1.642e-21, 2.645e-18, 3.165e-15, 1.385e-12, 1.09e-9))
PZT4 = TfModel((3.585e-27, 6.445e-22, 1.334e-17, 3.402e-13, 1.937e-8),
               (1.63e-21, 6.053e-18, 4.709e-12, 2.635e-9, 3.038e-4))
VCM9 = TfModel((9.159e-14, 8.132e-12),
               (1.788e-48, 8.236e-44, 2.493e-37, 9.52e-33, 8.076e-27, 2.537e-22, 3.715e-18, 6.76e-16,
                1.835e-12, 1.766e-10))
FS = 54000.0


def spec(model, unit=1e-3):
    return PlantSpec(name="x", model=model, output_unit_m=unit, input_unit="V")


def grid(plant) -> np.ndarray:
    lo = 1e-2 * float(np.min(np.abs(plant.poles)))
    return np.logspace(np.log10(lo), np.log10(2 * np.pi * 0.49 * FS), 800)


@pytest.mark.parametrize("model", [VCM4, PZT4, VCM9], ids=["vcm4", "pzt4", "vcm9"])
def test_realisation_matches_printed_polynomials(model):
    p = condition(spec(model), FS)
    w = grid(p)
    given = model_response(model, w) * 1e-3
    assert np.max(np.abs(p.response(w) - given) / np.abs(given)) < 1e-7
    # The raw companion form is hopeless, the modal form is not.
    assert p.conditioning["raw_companion"] > 1e10
    assert p.conditioning["eigenvectors"] < 10.0
    assert p.form == "modal"


def test_dc_gain_and_units():
    p = condition(spec(PZT4), FS)
    assert p.dc_gain == pytest.approx(1.937e-8 / 3.038e-4 * 1e-3, rel=1e-12)


def test_thesis_pzt_has_rhp_zeros_near_4_87_khz():
    _poles, zeros = model_poles_zeros(PZT4)
    rhp = [z for z in zeros if z.real > 0]
    assert len(rhp) == 2
    assert abs(rhp[0]) / (2 * np.pi) == pytest.approx(4873.6, rel=1e-3)


def test_zoh_is_step_invariant():
    """The discrete step response equals the continuous one at the sample instants."""
    p = condition(spec(VCM4), FS)
    n = 600
    t = np.arange(n) / FS
    # Continuous step response of the modal realisation, exactly: y(t) = C A^-1 (e^{At} - I) B + D.
    a, b, c, d = p.a, p.b, p.c, p.d
    cont = np.array([(c @ np.linalg.solve(a, (sla.expm(a * tk) - np.eye(a.shape[0])) @ b))[0, 0] + d[0, 0]
                     for tk in t])
    x = np.zeros(p.order)
    disc = np.empty(n)
    for k in range(n):
        disc[k] = (p.cd @ x)[0] + p.dd[0, 0]
        x = p.ad @ x + p.bd[:, 0]
    assert np.max(np.abs(disc - cont)) < 1e-10 * np.max(np.abs(cont))


def _same_plant_in(form: str):
    poles, zeros = model_poles_zeros(VCM4)
    gain = VCM4.num[0] / VCM4.den[0]
    if form == "zpk":
        return ZpkModel(tuple(zeros), tuple(poles), gain)
    p = condition(spec(VCM4, unit=1.0), FS)
    if form == "ss":
        return SsModel(tuple(map(tuple, p.a)), tuple(p.b[:, 0]), tuple(p.c[0]), float(p.d[0, 0]))
    raise AssertionError(form)


@pytest.mark.parametrize("form", ["zpk", "ss"])
def test_every_form_gives_the_same_plant(form):
    ref = condition(spec(VCM4), FS)
    other = condition(spec(_same_plant_in(form)), FS)
    w = grid(ref)
    assert np.max(np.abs(other.response(w) - ref.response(w)) / np.abs(ref.response(w))) < 1e-9
    assert np.max(np.abs(other.dresponse(w) - ref.dresponse(w)) / np.abs(ref.dresponse(w))) < 1e-9


def test_modal_form():
    modes = (Mode(112.0, 0.04, 0.7), Mode(1300.0, 0.03, 0.3))
    m = ModalModel(modes=modes, gain=2e-5, feedthrough=0.0)
    p = condition(spec(m, unit=1.0), FS)
    w = grid(p)
    assert np.max(np.abs(p.response(w) - model_response(m, w)) / np.abs(model_response(m, w))) < 1e-9
    assert p.dc_gain == pytest.approx(2e-5, rel=1e-12)


def test_repeated_poles_fall_back_to_a_balanced_realisation():
    p0 = -2 * np.pi * 300.0
    m = ZpkModel((), (complex(p0), complex(p0), complex(-2000.0, 9000.0), complex(-2000.0, -9000.0)), 1e9)
    p = condition(spec(m, unit=1.0), FS)
    assert p.form == "balanced"
    w = grid(p)
    assert np.max(np.abs(p.response(w) - model_response(m, w)) / np.abs(model_response(m, w))) < 1e-8


def test_fourteenth_order_pzt_is_refused_with_its_unstable_pair():
    root = Path(__file__).resolve().parents[1]
    with pytest.raises(config.ConfigError) as info:
        config.load(root / "examples" / "mini_odd_full.toml")
    msg = str(info.value)
    assert msg.startswith("plants.pzt.")
    assert "10453" in msg and "unstable mode pair" in msg


@pytest.mark.parametrize("form", ["zpk", "modal", "ss"])
def test_every_form_loads_from_a_config_and_designs(form):
    """A drive whose PZT is given in another form designs to the same loop figures."""
    from codegen.pipeline import build
    from conftest import pid_text
    text = pid_text()   # the PID baseline: its dual phase margin is a tuning target (45 deg)
    ref = condition(spec(PZT4), FS)
    def floats(x) -> str:
        return repr([float(v) for v in x])

    if form == "zpk":
        body = (f'form = "zpk"\nzeros = {[[float(z.real), float(z.imag)] for z in ref.zeros]}\n'
                f'poles = {[[float(p.real), float(p.imag)] for p in ref.poles]}\ngain = {float(ref.gain) / 1e-3!r}')
    elif form == "ss":
        body = (f'form = "ss"\na = [{", ".join(floats(r) for r in ref.a)}]\nb = {floats(ref.b[:, 0])}\n'
                f'c = {floats(ref.c[0] / 1e-3)}\nd = [[{float(ref.d[0, 0]) / 1e-3!r}]]')
    else:
        # Two modes: not the printed PZT, so only its conditioning is checked.
        body = ('form = "modal"\nmodes = [{ freq_hz = 1294.0, damping = 0.03, gain = 0.9 },'
                ' { freq_hz = 8450.0, damping = 0.03, gain = 0.1 }]\ngain = 6.376e-5')
    start = text.index("[plants.pzt]")
    end = text.index("[controller]")
    pzt = f"[plants.pzt]\n{body}\noutput_unit_m = 1e-3\ninput_unit = \"V\"\n\n"
    drive = config.loads(text[:start] + pzt + text[end:])
    if form == "modal":
        p = condition(drive.plants.pzt, FS)
        assert p.form == "modal, as given" and p.dc_gain == pytest.approx(6.376e-8, rel=1e-12)
        return
    b = build(drive)
    assert b.design.loops["dual"].closed_loop_stable
    w = grid(ref)
    assert np.allclose(b.plants.pzt.response(w), ref.response(w), rtol=1e-8)
    assert b.design.loops["dual"].phase_margin_deg == pytest.approx(45.0, abs=1e-6)


def test_the_hessenberg_response_equals_a_dense_solve_on_a_badly_scaled_system():
    """``lti.ss_response`` (Hessenberg once, then O(n^2) a point) against numpy's dense solve at
    every point, on a 30-state system whose states differ in size by 1e12 (as a plant in metres
    beside a controller's sections), up to and at its resonances."""
    from codegen.lti import ss_response
    rng = np.random.default_rng(3)
    n = 30
    poles = 0.999 * np.exp(1j * np.linspace(0.01, 3.0, n // 2))
    a = np.zeros((n, n))
    for k, p in enumerate(poles):
        a[2 * k:2 * k + 2, 2 * k:2 * k + 2] = [[p.real, p.imag], [-p.imag, p.real]]
    mix = np.eye(n) + 0.3 * np.triu(rng.standard_normal((n, n)), 1)
    grade = np.logspace(0, 12, n)
    t = mix * grade[None, :]
    a = np.linalg.solve(t, a @ t)
    b, c, d = rng.standard_normal((n, 1)), rng.standard_normal((1, n)), np.array([[0.5]])
    z = np.concatenate([np.exp(1j * np.linspace(0.0, np.pi, 3001)), poles * 1.0001])
    dense = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - a[None],
                            np.broadcast_to(b, (len(z), n, 1)).astype(complex))
    ref = (c @ dense)[:, 0, 0] + d[0, 0]
    got = ss_response(a, b, c, d, z, chunk=700)
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-9
    assert ss_response(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), d, z[:3]).tolist() == [0.5] * 3
