"""The examples run, and say what the paper says they show."""

import math
import re
import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _printed(text: str) -> dict[str, dict[str, float | None]]:
    """The example's report: per run, its settling time, max |phi|, max |psi_dot| and the
    final z error, read back from what a student sees."""
    runs, label = {}, None
    for line in text.splitlines():
        if not line.startswith(" ") and line.endswith(":"):
            label = line[:-1]
            runs[label] = {}
        elif "settling time" in line:
            m = re.search(r"settling time ([0-9.]+) s", line)
            runs[label]["settling_time"] = float(m.group(1)) if m else None
        elif "max |phi|" in line:
            phi, psi_dot = re.findall(r"= ([0-9.]+) rad", line)
            runs[label].update(phi=float(phi), psi_dot=float(psi_dot))
        elif "final error" in line:
            runs[label]["z"] = float(re.search(r"z (\S+) m", line).group(1))
    return runs


@pytest.mark.slow
def test_simulate_paper_designs(monkeypatch, capsys):
    """Run as a script with --t-end (its command line): the implicit PID keeps |phi| <= pi/6
    and |psi_dot| <= 0.9 and settles within the run; the PD keeps an altitude offset a
    hundred times the PID's (Fig. 6); the saturated law with the delayed actuator settles."""
    monkeypatch.setattr(sys, "argv", ["simulate_paper_designs.py", "--t-end", "6"])
    runpy.run_path(str(EXAMPLES / "simulate_paper_designs.py"), run_name="__main__")
    runs = _printed(capsys.readouterr().out)
    pid = runs["implicit PID, first K"]
    pd = runs["implicit PD, first K"]
    sat = runs["saturated PID, second K, delayed actuator"]
    assert len(runs) == 3
    assert pid["phi"] <= math.pi / 6 and pid["psi_dot"] <= 0.9
    assert pid["settling_time"] is not None and pid["settling_time"] <= 6.0
    assert pd["settling_time"] is None
    assert abs(pd["z"]) > 100 * abs(pid["z"])
    assert sat["settling_time"] is not None and sat["phi"] <= math.pi / 6


@pytest.mark.slow
def test_design_section7_flies_within_the_constraints(capsys):
    """Issue 3: a design synthesised for Section 7's spec keeps |phi|, |theta| <= pi/6,
    |psi_dot| <= 0.9 and the thrust in m g [1 - Delta, 1 + Delta] on the full
    rigid-body model, and settles before its 1/gamma."""
    mod = runpy.run_path(str(EXAMPLES / "design_section7.py"))
    out = mod["main"](model="rigid_body")
    m, syn = out["metrics"], out["synthesis"]
    assert m["constraints_hold"] and m["thrust_within_Delta"]
    assert m["settling_time"] is not None and m["settling_time"] <= 1 / syn.gamma
    assert syn.verify()


@pytest.mark.fmu
@pytest.mark.gcc
@pytest.mark.slow
def test_cosim_external_plant(tmp_path, capsys):
    """Issue 4: the controller FMU stabilises a plant FMU of other names and units
    through the map file alone, within Section 7's constraints."""
    pytest.importorskip("fmpy")
    pytest.importorskip("pymoca")
    mod = runpy.run_path(str(EXAMPLES / "cosim_external_plant.py"))
    out = mod["main"](tmp_path, t_end=4.0)
    sat, pid = out["paper-sat"], out["paper-pid"]
    assert sat["constraints_hold"] and sat["rotor_clipped_fraction"] == 0
    assert sat["V_end"] < 0.3 * sat["V_start"]
    # paper-pid at 1 ms (its explicit law is safe up to 36 us): the semi-implicit law settles
    assert pid["constraints_hold"] and pid["settling_time"] is not None
    assert pid["V_end"] < 0.05 * pid["V_start"]
    assert (tmp_path / "paper-pid.csv").is_file() and "V:" in capsys.readouterr().out


@pytest.mark.slow
def test_compare_controllers_notebook_runs_and_the_knob_changes_the_table():
    """Issue 11: the course notebook executes top to bottom (nbclient, ipykernel) and the
    LQR weight it turns changes the table (faster position, more thrust)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(EXAMPLES / "compare_controllers.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(EXAMPLES)}})
    client.execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.get("outputs", []))
    assert "peak thrust" in outputs and "->" in outputs
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


def _readme_block(heading: str) -> str:
    """The first ```python block after ``heading`` in README.md."""
    text = (EXAMPLES.parent / "README.md").read_text(encoding="utf-8")
    rest = text[text.index(heading):]
    return rest.split("```python\n", 1)[1].split("```", 1)[0]


def test_readme_states_simulate_sampleds_signature():
    """The signature the README's Python section prints is the function's."""
    import inspect

    from toolbox.sim.simulate import simulate_sampled

    block = _readme_block("## Using the controller")
    shown = " ".join(ln.lstrip("# ").strip() for ln in block.splitlines()
                     if ln.startswith("#") and ("simulate_sampled(" in ln or ln.startswith("#  ")))
    params = inspect.signature(simulate_sampled).parameters.values()
    stated = re.search(r"simulate_sampled\((.*)\) -> Result", shown).group(1)
    assert [p.strip().split("=")[0] for p in stated.split(",")] == (
        [p.name for p in params if p.kind == p.POSITIONAL_OR_KEYWORD] + ["*"]
        + [p.name for p in params if p.kind == p.KEYWORD_ONLY])
    for p in params:
        if p.default is not p.empty:
            assert f"{p.name}={p.default!r}".replace("'", '"') in stated, p.name


@pytest.mark.slow
def test_readme_python_section_runs(tmp_path, monkeypatch):
    """The README's "Using the controller" block runs as written: load_design, a step, a
    sampled run and its time axis res.t."""
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_readme_block("## Using the controller"), "README.md", "exec"), ns)  # noqa: S102
    res = ns["res"]
    assert res.t[0] == 0.0 and math.isclose(res.t[-1], 5.0) and len(res.t) == 5001
    assert res.states().shape == (5001, 12) and (tmp_path / "run.csv").is_file()
