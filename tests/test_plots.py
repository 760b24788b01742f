"""toolbox.studies.plots: Section 7 figures from a synthetic Result (headless, Agg)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolbox.studies import plots
from toolbox.sim.result import Result

SCENARIOS = ("pid_d", "pd_d", "pid_d_f1", "pid_d_f2", "pid_delay", "pid_delay_sat")
STATES = ("x", "y", "vx", "vy", "phi", "theta", "z", "psi",
          "phi_dot", "theta_dot", "vz", "psi_dot")


def synthetic_result(design: str = "synthetic", meta: dict | None = None) -> Result:
    t = np.linspace(0.0, 6.0, 601)
    decay = np.exp(-t)
    sig: dict[str, np.ndarray] = {}
    for i, n in enumerate(STATES):
        sig[n] = (0.1 + 0.05 * i) * decay * np.cos((1 + 0.3 * i) * t)
    sig["V"] = 0.8 * np.exp(-0.7 * t)
    sig["V_used"] = np.maximum(sig["V"], 0.05)  # differs once V < 0.05
    sig["u1"] = 20.0 + 2.0 * decay * np.sin(3 * t)
    for i, n in enumerate(("tau_phi", "tau_theta", "tau_psi")):
        sig[n] = 0.2 * decay * np.sin((2 + i) * t)
        sig["ubar_" + n] = sig[n].copy()
    sig["ubar_a_z"] = -1.5 * decay * np.cos(2 * t)
    for n in ("tau_phi", "tau_theta", "a_z", "tau_psi"):
        sig["zeta_I_" + n] = 0.01 * (1 - decay)
    for i in range(1, 5):
        sig[f"rotor_rpm_{i}"] = 5000 + 200 * decay * np.sin(i * t)
    sig["rotor_saturated"] = np.zeros_like(t)
    sig["outside_certificate"] = (sig["V"] > 1).astype(float)
    return Result(t, sig, {"design": design, **(meta or {})})


@pytest.fixture(scope="module")
def result() -> Result:
    return synthetic_result()


def test_figures_table():
    assert list(plots.FIGURES) == list(range(2, 18))
    assert {s for s, _, _ in plots.FIGURES.values()} == set(SCENARIOS)
    assert all(k in plots.KINDS for _, k, _ in plots.FIGURES.values())


@pytest.mark.slow
def test_save_figures_writes_all_sixteen(tmp_path, result):
    results = {name: result for name in SCENARIOS}
    written = plots.save_figures(results, tmp_path, dpi=60, strict=True)
    expected = [f"fig{n:02d}.png" for n in range(2, 18)]
    assert [p.name for p in written] == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == expected
    for p in written:
        data = p.read_bytes()
        assert data.startswith(b"\x89PNG"), p
        assert len(data) > 5_000, (p, len(data))


def test_missing_scenario_skips_or_raises(tmp_path, result):
    partial = {"pid_d": result}
    written = plots.save_figures(partial, tmp_path, dpi=50)
    assert [p.name for p in written] == ["fig02.png", "fig03.png", "fig04.png", "fig05.png"]
    with pytest.raises(ValueError, match="pid_delay_sat"):
        plots.save_figures(partial, tmp_path / "strict", strict=True)
    assert not (tmp_path / "strict").exists()


def test_fig4_constraint_lines_and_labels(result):
    fig = plots.plot_figure(4, result)
    (ax,) = fig.axes
    levels = {round(float(y), 9) for line in ax.get_lines()
              for y in [line.get_ydata()] if np.ptp(y) == 0 for y in [y[0]]}
    assert {0.9, -0.9} <= levels
    assert "(s)" in ax.get_xlabel()
    assert "(rad/s)" in ax.get_ylabel()
    assert fig._suptitle.get_text().startswith("Fig. 4.")
    assert "pid_d" in ax.get_title(loc="left") and "synthetic" in ax.get_title(loc="left")


def test_attitude_has_pi_over_6_and_every_axes_is_labelled(result):
    fig = plots.plot_figure(3, result)
    assert len(fig.axes) == 2
    ys = [line.get_ydata() for line in fig.axes[0].get_lines()]
    flat = {round(float(y[0]), 9) for y in ys if np.ptp(y) == 0}
    assert {round(math.pi / 6, 9), round(-math.pi / 6, 9)} <= flat
    for num in plots.FIGURES:
        f = plots.plot_figure(num, result)
        for ax in f.axes:
            assert ax.get_xlabel() == "t (s)"
            if ax.get_ylabel() != "log10 ||v||":  # dimensionless by definition
                assert "(" in ax.get_ylabel() and ")" in ax.get_ylabel()
            assert ax.get_legend() is not None
            assert all(g.get_visible() for g in ax.get_xgridlines() + ax.get_ygridlines())


def test_log_norm_data(result):
    fig = plots.plot_figure(5, result)
    (ax,) = fig.axes
    v = np.column_stack([result[n] for n in ("x", "y", "phi", "theta", "z", "psi")])
    expected = np.log10(np.sqrt((v ** 2).sum(axis=1)))
    (line,) = ax.get_lines()
    np.testing.assert_allclose(line.get_xdata(), result.t)
    np.testing.assert_allclose(line.get_ydata(), expected, rtol=1e-12)
    assert ax.get_ylabel() == "log10 ||v||"


def test_V_used_dashed_only_when_different(result):
    assert len(plots.plot_figure(12, result).axes[0].get_lines()) == 2
    same = synthetic_result()
    same.signals["V_used"] = same.signals["V"].copy()
    assert len(plots.plot_figure(12, same).axes[0].get_lines()) == 1


def test_thrust_hover_reference():
    lines = plots.plot_figure(17, synthetic_result()).axes[0].get_lines()
    assert len(lines) == 1
    r = synthetic_result(meta={"mass": 2.0, "g": 9.81})
    lines = plots.plot_figure(17, r).axes[0].get_lines()
    assert len(lines) == 2
    np.testing.assert_allclose(lines[1].get_ydata(), [19.62, 19.62])


def test_inputs_two_panels(result):
    ax1, ax2 = plots.plot_figure(16, result).axes
    assert [line.get_label() for line in ax1.get_lines()] == ["tau_phi", "tau_theta", "tau_psi"]
    assert "(N m)" in ax1.get_ylabel() and "(m/s^2)" in ax2.get_ylabel()


def test_unknown_figure(result):
    with pytest.raises(ValueError, match="no figure"):
        plots.plot_figure(1, result)


def test_plot_comparison(tmp_path):
    a, b = synthetic_result("A"), synthetic_result("B")
    b.signals["x"] = b.signals["x"] * 2
    out = tmp_path / "cmp" / "compare.png"
    fig = plots.plot_comparison({"implicit": a, "classical": b}, ["x", "psi_dot"], out)
    assert out.read_bytes().startswith(b"\x89PNG")
    assert len(fig.axes) == 2
    for ax in fig.axes:
        assert [line.get_label() for line in ax.get_lines()] == ["implicit", "classical"]
        assert ax.get_xlabel() == "t (s)"
    assert fig.axes[0].get_ylabel() == "x (m)"
    assert fig.axes[1].get_ylabel() == "psi_dot (rad/s)"


def test_plot_comparison_draws_the_second_dashed_and_their_difference():
    """Curves that coincide both show: the second result dashed over the first, and with
    difference=True a last panel of second minus first, per signal."""
    a, b = synthetic_result("A"), synthetic_result("B")
    b.signals["x"] = b.signals["x"] + 1e-3
    fig = plots.plot_comparison({"cosim": a, "in-process": b}, ["x", "z"], difference=True)
    assert len(fig.axes) == 3
    first, second = fig.axes[0].get_lines()
    assert first.get_linestyle() == "-" and second.get_linestyle() != "-"
    dx, dz = fig.axes[2].get_lines()
    np.testing.assert_allclose(dx.get_ydata(), 1e-3, rtol=1e-9)      # x + 1e-3 - x: round-off
    assert np.all(dz.get_ydata() == 0)
    assert "in-process - cosim" in fig.axes[2].get_ylabel()
    with pytest.raises(ValueError, match="exactly two"):
        plots.plot_comparison({"a": a}, ["x"], difference=True)


def test_fig16_torques_are_told_apart():
    """tau_phi, tau_theta, tau_psi differ in width, style or markers (Fig. 16: tau_theta's
    limit cycle covers tau_phi and tau_psi, which both sit near -d), tau_phi drawn above
    tau_theta."""
    ax1, _ = plots.plot_figure(16, synthetic_result()).axes
    phi, theta, psi = ax1.get_lines()
    styles = {(ln.get_linestyle(), ln.get_linewidth(), ln.get_marker()) for ln in (phi, theta, psi)}
    assert len(styles) == 3
    assert phi.get_zorder() > theta.get_zorder() and phi.get_linewidth() > theta.get_linewidth()


def test_every_figure_has_a_caption():
    for n, (scenario, kind, _) in plots.FIGURES.items():
        cap = plots.figure_caption(n)
        assert cap.startswith(f"Fig. {n},") and scenario in cap and plots.KIND_CAPTIONS[kind] in cap
    assert "design mine" in plots.figure_caption(2, design="mine")
    with pytest.raises(ValueError, match="no figure"):
        plots.figure_caption(1)


@pytest.mark.parametrize("values, bound", [
    ([0.0] * 5 + [-0.1, -0.05, -0.003], 0.0),       # runs exactly at the bound (t = 0)
    ([0.0, 0.0, 0.02, -0.1], 0.0),                  # and violations above it
    ([1.0, 0.5, 0.97, 0.2], 1.0),                   # value / bound, claimed <= 1
    ([0.0, 0.0], 0.0)])                             # all at the bound
def test_histogram_bins_put_the_bound_on_the_holding_side(values, bound):
    """The bound is an edge and bins are (e_k, e_k+1]: a value equal to the bound counts in
    the bin whose right edge it is, left of the claim's line; every value is counted once."""
    from toolbox.studies.report import holding_side_bins

    counts, edges = holding_side_bins(np.array(values), bound)
    assert counts.sum() == len(values) and len(edges) == len(counts) + 1
    k = int(np.argmin(np.abs(edges - bound)))
    assert edges[k] == bound and k >= 1
    at = sum(v == bound for v in values)
    below = sum(edges[k - 1] < v < bound for v in values)
    assert counts[k - 1] == at + below                  # the bin (e_k-1, bound]
    assert counts[k:].sum() == sum(v > bound for v in values)
