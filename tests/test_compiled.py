"""The compiled controller: casadi-generated C of the whole step (toolbox.codegen), the
kernel library through ctypes (ImplicitPID(design, kernel=PATH)), the C controller FMU
(FMI 2.0 and 3.0) and a C host that flies it with the plant FMU, no Python in the process.

The reference is the numpy runtime, ImplicitPID.step, an independent implementation
of Eq. (27)/(30)/(53) (warm-started Halley on the V polynomial, numpy mat-vecs) that
shares no code with the casadi graph; the FMU is compared with the Python FMU's
master run (qpid cosim) and with fmpy's own simulate_fmu.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.design import load_design
from fmu_qpid.kernel import (
    IN,
    KERNEL_INPUTS,
    KERNEL_OUTPUTS,
    KERNEL_PARAMETERS,
    OUT,
    CompiledKernel,
    KernelError,
    kernel_key,
    parameter_vector,
)
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from fmu_qpid.slave import BOOLEAN_OUTPUTS, REAL_OUTPUTS
from fmu_qpid.validate import InputError

ca = pytest.importorskip("casadi")

from toolbox import codegen  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "specs" / "paper.toml"
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None,
                               reason="the compiled controller needs gcc")
pytestmark = needs_gcc

#: Agreement of the compiled step with ImplicitPID (issue 13): relative, and absolute
#: for outputs near zero.
RTOL, ATOL = 1e-9, 1e-12


# -- fixtures ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def synth_json(tmp_path_factory):
    """The design `qpid design --spec examples/specs/paper.toml --out d.json` writes."""
    from click.testing import CliRunner

    from toolbox.cli import main

    out = tmp_path_factory.mktemp("synth") / "d.json"
    r = CliRunner().invoke(main, ["design", "--spec", str(SPEC), "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def kernels(tmp_path_factory, synth_json):
    """name -> (design, kernel library) for paper-pid, paper-sat and the synthesised design."""
    folder = tmp_path_factory.mktemp("kernels")
    out = {}
    for name in ("paper-pid", "paper-sat", str(synth_json)):
        d = load_design(name)
        out[d.name if name != str(synth_json) else "synth"] = (
            d, codegen.build_kernel(d, folder / f"{d.name}.so"))
    return out


def command_vector(cmd, state):
    """Every output of a step: the Command's numbers and the new controller state."""
    return np.array([*cmd.ubar, cmd.u1, *cmd.tau, *cmd.rotor_rpm, cmd.V, cmd.V_used,
                     *state.zeta_I, *state.zeta_I_dot], dtype=float)


def assert_agree(got, ref, what):
    err = np.abs(got - ref)
    bound = RTOL * np.abs(ref) + ATOL
    worst = int(np.argmax(err / bound))
    assert np.all(err <= bound), (f"{what}: entry {worst}: {got[worst]!r} against "
                                  f"{ref[worst]!r} ({err[worst]:.3g} > {bound[worst]:.3g})")


# -- the generated function ------------------------------------------------------------
def test_layout_is_the_fmu_interface():
    """The kernel's first outputs are the controller FMU's outputs in value-reference order,
    and its run-time parameters are the FMU's parameters."""
    flat = [(name, i) for name, n in KERNEL_OUTPUTS for i in range(n)]
    fmu = {"u1": ("u1", 0), "tau_phi": ("tau", 0), "tau_theta": ("tau", 1),
           "tau_psi": ("tau", 2), "V": ("V", 0), "V_used": ("V_used", 0),
           "outside_certificate": ("outside_certificate", 0), "saturated": ("saturated", 0)}
    for k in range(1, 5):
        fmu[f"rotor_rpm_{k}"] = ("rotor_rpm", k - 1)
        fmu[f"rotor_thrust_{k}"] = ("rotor_thrust", k - 1)
    names = [n for n, _, _ in REAL_OUTPUTS] + [n for n, _ in BOOLEAN_OUTPUTS if n != "certified"]
    assert flat[:len(names)] == [fmu[n] for n in names]
    from fmu_qpid.slave import VARIABLES
    assert set(KERNEL_PARAMETERS) == {v.name for v in VARIABLES if v.causality == "parameter"}
    assert IN["parameters"].stop == sum(n for _, n in KERNEL_INPUTS)


def test_generated_step_is_plain_sx_with_a_fixed_cost():
    F = codegen.kernel_function(load_design("paper-sat"))
    assert F.is_a("SXFunction") and F.n_in() == F.n_out() == 1
    assert F.nnz_in(0) == IN["parameters"].stop and F.nnz_out(0) == OUT["V_error"].stop
    assert F.sz_w() < 1000             # (its work array lives on the C stack)


# -- the kernel library against ImplicitPID -----------------------------------------------
def replay(design, kernel, sigmas, times, *, setpoint=None, **kw):
    """Both controllers over the same measurements, each chained on its own state: the
    largest disagreement and the saturated flags of each."""
    ref = ImplicitPID(design, **kw)
    fast = ImplicitPID(design, kernel=kernel, **kw)
    rows_ref, rows_fast, flags = [], [], []
    for t, s in zip(times, sigmas):
        a = ref.step(float(t), s, setpoint)
        b = fast.step(float(t), s, setpoint)
        rows_ref.append(command_vector(a, ref.state))
        rows_fast.append(command_vector(b, fast.state))
        flags.append((a.saturated, b.saturated, a.outside_certificate, b.outside_certificate))
    return np.array(rows_fast), np.array(rows_ref), np.array(flags)


LOOPS = {   # design: (dt, horizon, controller options) of a sampled closed loop
    "paper-sat": (1e-3, 4.0, {}),
    "paper-pid": (2.5e-5, 0.3, {"V_floor": 0.05}),
    "synth": (4e-4, 3.0, {"V_floor": 0.05}),
}


@pytest.mark.parametrize("name", sorted(LOOPS))
def test_kernel_equals_ImplicitPID_along_a_closed_loop(kernels, name):
    """Section 7's sigma0 and d, simulate_sampled with the numpy controller at a safe dt;
    the compiled and the numpy controller then step through its measurements: every
    output (ubar, u1, tau, rotor speeds, V, V_used, the integral state and its rate)
    within 1e-9 relative or 1e-12 absolute, identical flags."""
    from toolbox.simulate import simulate_sampled

    d, lib = kernels[name]
    dt, t_end, kw = LOOPS[name]
    res = simulate_sampled(ImplicitPID(d, **kw), SECTION7_SIGMA0, t_end, dt,
                           d=SECTION7_DISTURBANCE)
    got, ref, flags = replay(d, lib, res.states(), res.t, **kw)
    assert_agree(got.ravel(), ref.ravel(), f"{name} closed loop")
    np.testing.assert_array_equal(flags[:, 0], flags[:, 1])
    np.testing.assert_array_equal(flags[:, 2], flags[:, 3])
    if name == "paper-sat":
        assert ref[:, 12].min() < 0.2      # (the loop went below V_a: both branches seen)


@pytest.mark.parametrize("kw", [{}, {"integral": False}, {"saturation": None, "V_floor": 0.05},
                                {"saturation": None}, {"saturation": (0.3, 0.8)}],
                         ids=["sat", "sat_pd", "floor", "implicit", "other_levels"])
def test_kernel_equals_ImplicitPID_from_1e_minus_8_to_1e6(kernels, kw):
    """Random states with |zeta| log-uniform over 1e-8 .. 1e6 (and entries spread over
    decades), random integral states, a setpoint, every law variant; zeta = 0 exactly."""
    d, lib = kernels["paper-sat"]
    rng = np.random.default_rng(13)
    n = 300
    Z = rng.normal(size=(n, 12))
    Z *= 10.0 ** rng.uniform(-8, 6, size=(n, 1)) / np.linalg.norm(Z, axis=1, keepdims=True)
    Z[n // 2:] = rng.normal(size=(n - n // 2, 12)) * 10.0 ** rng.uniform(-8, 3, size=(n - n // 2, 12))
    Z[:, 4:6] = np.clip(Z[:, 4:6], -1.2, 1.2)       # (cos phi cos theta > 0)
    worst = 0.0
    for k, s in enumerate(Z):
        sp = None if k % 3 else rng.normal(size=4) * 0.1
        ref = ImplicitPID(d, **kw)
        fast = ImplicitPID(d, kernel=lib, **kw)
        state = {"zeta_I": tuple(rng.normal(size=4) * 0.1),
                 "zeta_I_dot": tuple(rng.normal(size=4)), "t": 0.0, "V": None, "V_prev": None}
        ref.state, fast.state = state, state
        a, b = ref.step(1e-3, s, sp), fast.step(1e-3, s, sp)
        got, want = command_vector(b, fast.state), command_vector(a, ref.state)
        assert a.saturated == b.saturated
        assert_agree(got, want, f"state {k} (|zeta| ~ {np.linalg.norm(s):.2g})")
        worst = max(worst, float(np.max(np.abs(got - want) / (np.abs(want) + 1e-300))))
    # zeta = 0: V = 0, ubar = zeta_I, no integration
    for c in (ImplicitPID(d, **kw), ImplicitPID(d, kernel=lib, **kw)):
        c.state = {"zeta_I": (0.1, -0.2, 0.3, 0.05), "zeta_I_dot": (0.0,) * 4, "t": 0.0,
                   "V": None, "V_prev": None}
        cmd = c.step(1e-3, np.zeros(12))
        assert cmd.V == 0.0 and cmd.V_used == 0.0 and cmd.ubar == (0.1, -0.2, 0.3, 0.05)
        assert c.state.zeta_I_dot == (0.0,) * 4


def test_kernel_V_solve_converges_with_its_fixed_iterations(kernels):
    """The generated V solve's own error estimate, over 54 000 states of |zeta| spanning
    14 decades, for the three designs: far below the refusal limit, with one polish
    step of margin (3 + 3 steps already reach it)."""
    rng = np.random.default_rng(5)
    n = 6000
    Z1 = rng.normal(size=(n, 12))
    Z1 *= 10.0 ** rng.uniform(-8, 6, size=(n, 1)) / np.linalg.norm(Z1, axis=1, keepdims=True)
    Z2 = rng.normal(size=(n, 12)) * 10.0 ** rng.uniform(-8, 6, size=(n, 12))
    Z3 = rng.normal(size=(n, 12)) * 10.0 ** rng.uniform(-3, 1, size=(n, 12))
    Z = np.vstack([Z1, Z2, Z3])
    from fmu_qpid.homogeneous import solve_V
    from toolbox.symbolic import Lyapunov

    for d, _ in kernels.values():
        lyap = Lyapunov(d.P, d.weights)
        z = ca.SX.sym("z", 12)
        for polish in (codegen.KERNEL_POLISH - 1, codegen.KERNEL_POLISH):
            s = lyap.newton_solve(z, codegen.KERNEL_ITERATIONS, polish)
            V, err = (np.array(o).ravel() for o in ca.Function("V", [z], [s.V, s.error])
                      .map(len(Z))(Z.T))
            ref = np.array([solve_V(x, d.P) for x in Z[::10]])
            assert np.abs(V[::10] / ref - 1).max() < 1e-14
            assert err.max() < 1e-14, (d.name, polish, err.max())


def test_kernel_refuses_what_the_numpy_step_refuses(kernels):
    """A non-finite measurement or setpoint, a command that would not be finite, a time
    before the last step: the same InputError as ImplicitPID.step, the state unchanged."""
    d, lib = kernels["paper-sat"]
    s = np.array(SECTION7_SIGMA0)
    nan_phi = s.copy()
    nan_phi[4] = math.nan
    both = [ImplicitPID(d), ImplicitPID(d, kernel=lib)]
    for c in both:
        c.step(0.0, s)
    before = both[0].state
    assert both[1].state.t == before.t

    def messages(t, sigma, setpoint=None, state=None):
        out = []
        for c in both:
            if state is not None:
                c.state = state
            kept = c.state
            with pytest.raises(InputError) as err:
                c.step(t, sigma, setpoint)
            assert c.state == kept
            out.append(str(err.value))
        assert out[0] == out[1]
        return out[0]

    assert "phi = nan" in messages(1e-3, nan_phi)
    assert "expected 12 finite numbers" in messages(1e-3, [*s[:7], math.inf, *s[8:]])
    assert "z_ref" in messages(1e-3, s, (0.0, 0.0, math.nan, 0.0))
    assert "before the previous step" in messages(-1.0, s)
    huge = {**before.to_dict(), "zeta_I_dot": [1e306, 0.0, 0.0, 0.0]}
    assert "the command is not finite" in messages(1e3, s, state=huge)   # zeta_I overflows
    for c in both:
        c.state = before
    np.testing.assert_allclose(command_vector(both[1].step(1e-3, s), both[1].state),
                               command_vector(both[0].step(1e-3, s), both[0].state), rtol=1e-12)


def test_kernel_of_another_design_or_airframe_is_refused(kernels, tmp_path):
    d_sat, lib_sat = kernels["paper-sat"]
    d_pid, _ = kernels["paper-pid"]
    with pytest.raises(KernelError, match="generated for design 'paper-sat'.*paper-pid"):
        ImplicitPID(d_pid, kernel=lib_sat)
    from fmu_qpid.params import QuadrotorParams
    with pytest.raises(KernelError, match="airframe"):
        ImplicitPID(d_sat, kernel=lib_sat, params=QuadrotorParams(mass=1.2))
    with pytest.raises(KernelError, match="ki_denominator"):
        ImplicitPID(d_sat, kernel=lib_sat, ki_denominator="implicit")
    with pytest.raises(KernelError, match="no shared library.*qpid build-kernel"):
        ImplicitPID(d_sat, kernel=tmp_path / "missing.so")
    (tmp_path / "junk.so").write_bytes(b"not a library")
    with pytest.raises(KernelError, match="not a kernel library"):
        ImplicitPID(d_sat, kernel=tmp_path / "junk.so")
    # the same design under another airframe or denominator is another kernel
    other = codegen.build_kernel(d_sat, tmp_path / "implicit.so", ki_denominator="implicit")
    ImplicitPID(d_sat, kernel=other, ki_denominator="implicit")
    assert kernel_key(d_sat) != kernel_key(d_sat, ki_denominator="implicit")


def test_kernel_without_a_compiler_is_a_clear_error(tmp_path):
    with pytest.raises(RuntimeError, match="'no-such-cc' not found.*needs gcc"):
        codegen.build_kernel("paper-sat", tmp_path / "k.so", cc="no-such-cc")
    assert not (tmp_path / "k.so").exists()


def test_kernel_cache_is_keyed_by_the_design(tmp_path, monkeypatch, synth_json):
    """kernel_path builds once per design content into the user's cache folder; an
    edited design (same name, other gains) gets its own library."""
    monkeypatch.setenv("QPID_CACHE_DIR", str(tmp_path / "cache"))
    p1 = codegen.kernel_path("paper-sat")
    assert p1.parent == tmp_path / "cache" and p1.is_file()
    mtime = p1.stat().st_mtime_ns
    assert codegen.kernel_path("paper-sat") == p1 and p1.stat().st_mtime_ns == mtime
    d = load_design(synth_json)
    from dataclasses import replace
    edited = replace(d, K=d.K * (1 + 1e-9))
    assert codegen.kernel_path(edited) != codegen.kernel_path(d)
    CompiledKernel(codegen.kernel_path(edited), edited)


def test_parameter_vector_follows_the_names():
    v = parameter_vector(False, (0.2, 1.0), None)
    assert dict(zip(KERNEL_PARAMETERS, v)) == {"integral": 0.0, "saturation": 1.0, "V_a": 0.2,
                                               "V_b": 1.0, "V_floor": 0.0}
    v = parameter_vector(True, None, 0.05)
    assert dict(zip(KERNEL_PARAMETERS, v))["V_floor"] == 0.05
