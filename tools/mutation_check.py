"""Mutation check: plant deliberate bugs in a copy of the code and show which tests catch each.

Each mutation flips one term of model (3) ``g``, of a Jacobian (the model's and the filters' own inline
copies), of the PI law (docs/model.md, 'The PI cascade'), or of a noise factor (plant, sensor, prior, filter). For
each, the script copies ``src/`` and ``tests/`` to a temporary folder, applies the one textual change (which must match
exactly once), deletes every numba cache there (kernels inline their helpers, so a cached caller would keep
the unmutated code), and runs that mutation's targeted tests against the copy (``PYTHONPATH`` pointing at
it). The tests are chosen to be fast and never include the replays of stored results (tests/replay/test_docs.py),
which show that data and code agree, not that the code is right. A mutation that no test catches is a gap.

Writes docs/results/mutation.json (every test's outcome per mutation) and docs/mutation.md (mutation, file,
the tests that caught it), and exits 1 if a mutation survived or the unmutated copy fails its tests.

    python tools/mutation_check.py [--only NAME[,NAME] [--keep-baseline]] [--list] [--jobs 1] [--render]

``--only`` checks the named mutations (and the unmutated copy) and replaces their rows in the stored results,
keeping the others.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs/results/mutation.json"

MODEL = [
    f"tests/unit/test_model.py::{t}"
    for t in (
        "test_g_matches_hand_computed_model_3",
        "test_load_torque_slows_omega_by_p_dt_over_j",
        "test_jacobian_a_matches_central_differences_fixed_states",
        "test_jacobian_a_symbolically_with_sympy",
        "test_reduced_a_and_c_match_central_differences",
        "test_reduced_model_is_the_omega_theta_part_of_model_3",
        "test_reduced_jacobians_symbolically_with_sympy",
    )
]
PLANT = ["tests/unit/test_plant_noise.py"]
EKF = ["tests/unit/test_estimators.py::test_ekf_matches_filterpy"]
REDUCED = ["tests/unit/test_estimators.py::test_reduced_ekf_matches_its_equations_in_numpy"]
PI = ["tests/unit/test_pi.py"]
PRIOR = ["tests/loop/test_engine.py::test_true_initial_states_follow_the_prior"]
OWN_LOOP = ["tests/loop/test_engine.py::test_each_closed_loop_runs_its_own_code_when_two_processes_cached_them"]


DYN = "model/dynamics.py"  # the motor's equations


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str  # under src/pmsm/
    old: str
    new: str
    tests: tuple[str, ...]


M = [
    # --- model (3), g
    Mutation("g: sign of the back-EMF in i_alpha", DYN, "co.a * i_a + co.b * w * s + co.c * u_a,",
             "co.a * i_a - co.b * w * s + co.c * u_a,", (*MODEL, *PLANT)),
    Mutation("g: sign of the back-EMF in i_beta", DYN, "co.a * i_b - co.b * w * c + co.c * u_b,",
             "co.a * i_b + co.b * w * c + co.c * u_b,", (*MODEL, *PLANT)),
    Mutation("g: input of i_alpha dropped", DYN, "co.b * w * s + co.c * u_a,",
             "co.b * w * s + 0.0 * u_a,", (*MODEL, *PLANT)),
    Mutation("g: torque term with + i_alpha sin", DYN, "co.e * (i_b * c - i_a * s) - co.load * T_L,",
             "co.e * (i_b * c + i_a * s) - co.load * T_L,", (*MODEL, *PLANT)),
    Mutation("g: load torque sign", DYN, "co.e * (i_b * c - i_a * s) - co.load * T_L,",
             "co.e * (i_b * c - i_a * s) + co.load * T_L,",
             (*MODEL,
              "tests/loop/test_simulation.py::test_load_torque_is_applied_and_rejected_by_the_speed_integrator")),
    Mutation("g: angle integrates half the speed", DYN, "th + co.dt * w,",
             "th + 0.5 * co.dt * w,", (*MODEL, *PLANT)),
    Mutation("coefficient a: Rs dt / Ls scaled by 1.01", "model/params.py", "a=1.0 - m.Rs * m.dt / m.Ls,",
             "a=1.0 - 1.01 * m.Rs * m.dt / m.Ls,", ("tests/unit/test_params.py", *MODEL)),
    Mutation("coefficient e: p instead of p^2", "model/params.py", "e=m.dt * m.kp * m.p**2 * m.Psi_pm / m.J,",
             "e=m.dt * m.kp * m.p * m.Psi_pm / m.J,", ("tests/unit/test_params.py", *MODEL)),
    # --- Jacobians
    Mutation("A[0,3]: cos -> sin", DYN, "A[0, 3] = co.b * x[2] * c", "A[0, 3] = co.b * x[2] * s", MODEL),
    Mutation("A[1,3]: sign", DYN, "A[1, 3] = co.b * x[2] * s", "A[1, 3] = -co.b * x[2] * s", MODEL),
    Mutation("A[2,3]: - i_alpha cos", DYN, "A[2, 3] = -co.e * (x[1] * s + x[0] * c)",
             "A[2, 3] = -co.e * (x[1] * s - x[0] * c)", MODEL),
    Mutation("A[3,2]: dt dropped", DYN, "A[3, 2] = co.dt", "A[3, 2] = 0.0", MODEL),
    Mutation("EKF's inline A13: sign", "estimators/ekf.py", "        co.b * w * s,\n",
             "        -co.b * w * s,\n", EKF),
    Mutation("EKF's inline A23: sign", "estimators/ekf.py", "-co.e * (i_b * s + i_a * c),",
             "co.e * (i_b * s + i_a * c),", EKF),
    Mutation("EKF's inline A (row 4): dt dropped", "estimators/ekf.py", "        co.dt * v2 + v3,\n",
             "        v3,\n", EKF),
    Mutation("reduced A[0,1]: sign of i_alpha cos", DYN,
             "A[0, 1] = -co.e * (i_beta * math.sin(theta) + i_alpha * math.cos(theta))",
             "A[0, 1] = -co.e * (i_beta * math.sin(theta) - i_alpha * math.cos(theta))", MODEL),
    Mutation("reduced C[1,1]: sign", DYN, "C[1, 1] = co.b * omega * s", "C[1, 1] = -co.b * omega * s", MODEL),
    Mutation("reduced EKF's inline A01: sign of i_alpha cos", "estimators/reduced_ekf.py",
             "A01 = -co.e * (i_b * s + i_a * c)", "A01 = -co.e * (i_b * s - i_a * c)", REDUCED),
    # --- the PI law (docs/model.md, 'The PI cascade')
    Mutation("PI: back-EMF compensation u_q -= omega Psi_pm", "controllers/pi.py", "u_q += omega * co.Psi_pm",
             "u_q -= omega * co.Psi_pm", PI),
    Mutation("PI: d decoupling sign", "controllers/pi.py", "u_d -= omega * co.Lq * i_q_ref",
             "u_d += omega * co.Lq * i_q_ref", PI),
    Mutation("PI: speed integral on S_{t-1} only", "controllers/pi.py", "i_q_ref = p.Pi * eps + p.Ii * S0",
             "i_q_ref = p.Pi * eps + p.Ii * (S0 - eps)", PI),
    Mutation("PI: i_q with + sin", "controllers/pi.py", "i_q = -s * i_alpha + c * i_beta",
             "i_q = s * i_alpha + c * i_beta", PI),
    Mutation("PI: inverse Park, sign of u_d in u_beta", "truth/inverter.py", "s * u_d + c * u_q)",
             "-s * u_d + c * u_q)", PI),
    Mutation("PI: the q current loop's proportional gain 5% low", "controllers/pi.py", "u_q = p.Pu * eps_q + p.Iu * S2",
             "u_q = 0.95 * p.Pu * eps_q + p.Iu * S2", PI),
    # --- noise factors
    Mutation("plant: Q(3,3) scaled by 1.1", "truth/plants.py",
             "PlantParams(coeffs(config), psd_factor(config.noise.Q_array))",
             "PlantParams(coeffs(config), psd_factor(config.noise.Q_array @ np.diag([1.0, 1.0, 1.0, 1.1])))", PLANT),
    Mutation("plant: R scaled by 1.1", "truth/sensor.py", "psd_factor(config.noise.R_array)",
             "psd_factor(1.1 * config.noise.R_array)", PLANT),
    Mutation("plant: no process noise on the angle", "truth/plants.py",
             "    for i in range(4):\n        x_next[i] += F[i, 0]",
             "    for i in range(3):\n        x_next[i] += F[i, 0]", PLANT),
    Mutation("sensor: both axes draw the same normal", "truth/sensor.py", "y_beta + F[1, 0] * z0 + F[1, 1] * z1",
             "y_beta + F[1, 0] * z0 + F[1, 1] * z0", PLANT),
    Mutation("prior: the angle reuses the speed's normal", "loop/step.py", "F0[i, 2] * z[2] + F0[i, 3] * z[3]",
             "F0[i, 2] * z[2] + F0[i, 3] * z[2]", PRIOR),
    Mutation("EKF: Q scaled by 1.5", "estimators/ekf.py",
             "EKFParams(coeffs(config), config.noise.Q_array, config.noise.R_array)",
             "EKFParams(coeffs(config), 1.5 * config.noise.Q_array, config.noise.R_array)", EKF),
    Mutation("EKF: R scaled by 0.5", "estimators/ekf.py",
             "EKFParams(coeffs(config), config.noise.Q_array, config.noise.R_array)",
             "EKFParams(coeffs(config), config.noise.Q_array, 0.5 * config.noise.R_array)", EKF),
    # --- one process, several closed loops: each cell must run its own loop
    Mutation("jit: closures keep numba's symbol (the first cached loop serves the second)", "numerics/jit.py",
             "            _qualify(f, ident)\n", "            pass\n", OWN_LOOP),
    Mutation("engine: loops keyed without the controller (one loop for pi and oracle)", "loop/engine.py",
             "c.init, c.step)\n    key += (p.block_step, p.block_init, e.block_init, e.block_step, "
             "c.block_init, c.block_step)",
             "c.init)\n    key += (p.block_step, p.block_init, e.block_init, e.block_step, c.block_init)",
             OWN_LOOP),
]  # fmt: skip


def make_copy(dest: Path, mutation: Mutation | None) -> None:
    for part in ("src", "tests"):
        shutil.copytree(ROOT / part, dest / part, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    if mutation is None:
        return
    target = dest / "src/pmsm" / mutation.path
    text = target.read_text()
    if text.count(mutation.old) != 1:
        raise SystemExit(f"mutation {mutation.name!r}: the text to change occurs {text.count(mutation.old)} times")
    target.write_text(text.replace(mutation.old, mutation.new))


def run_tests(dest: Path, tests: tuple[str, ...], timeout: float) -> tuple[list[str], list[str], float]:
    """Run ``tests`` in the copy; returns (failed, passed) test ids and the wall time."""
    report = dest / "report.xml"
    env = {**os.environ, "PYTHONPATH": str(dest / "src"), "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("NUMBA_CACHE_DIR", None)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={report}", *tests]
    subprocess.run(cmd, cwd=dest, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    failed, passed = [], []
    if report.exists():
        for case in ET.parse(report).getroot().iter("testcase"):
            name = f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name')}".replace("tests/", "", 1)
            bad = any(child.tag in ("failure", "error") for child in case)
            (failed if bad else passed).append(name)
    return failed, passed, wall


def check(mutation: Mutation | None, timeout: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="pmsm-mutant-") as tmp:
        dest = Path(tmp)
        make_copy(dest, mutation)
        tests = mutation.tests if mutation is not None else tuple(sorted({t for m in M for t in m.tests}))
        failed, passed, wall = run_tests(dest, tests, timeout)
    return {"mutation": mutation, "failed": failed, "passed": passed, "wall_s": wall}


def _grouped(tests: list[str]) -> str:
    """Test ids with their parameter cases folded: ``a.py::t[0]``, ``a.py::t[1]`` -> ``a.py::t`` (2 cases)."""
    counts: dict[str, int] = {}
    for t in tests:
        base = t.split("[", 1)[0]
        counts[base] = counts.get(base, 0) + 1
    return ", ".join(f"`{b}`" + (f" ({n} cases)" if n > 1 else "") for b, n in counts.items())


def render(results: list[dict], baseline: dict) -> str:
    lines = [
        "# Mutation check",
        "",
        "Generated by `python tools/mutation_check.py` (do not edit by hand). Each row is one deliberate bug planted",
        "in a copy of the code; the last column lists the tests that failed on it. The tests run are fast targeted",
        "ones and never the replays of stored results (tests/replay/test_docs.py), which prove that data and code",
        "agree, not that the code is right. Before the mutations, the same tests pass on the unmutated copy "
        f"({len(baseline['passed'])} passed, {len(baseline['failed'])} failed).",
        "",
        "| mutation | file | old -> new | caught by |",
        "|---|---|---|---|",
    ]
    for m in results:
        caught = _grouped(m["failed"]) or "**not caught**"
        lines.append(f"| {m['name']} | `{m['path']}` | `{m['old']}` -> `{m['new']}` | {caught} |")
    survived = sum(1 for m in results if not m["failed"])
    lines += ["", f"{len(results)} mutations, {len(results) - survived} caught, {survived} not caught."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="comma-separated mutation names (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--jobs", type=int, default=1, help="mutations checked at once (CPU is shared: default 1)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutation")
    ap.add_argument("--out", type=Path, default=ROOT / "docs/mutation.md")
    ap.add_argument("--keep-baseline", action="store_true", help="with --only: keep the stored unmutated run")
    ap.add_argument("--render", action="store_true", help="only rewrite the table from docs/results/mutation.json")
    args = ap.parse_args()
    if args.render:
        store = json.loads(RESULTS.read_text())
        args.out.write_text(render(store["mutations"], store["baseline"]))
        return
    if args.list:
        for m in M:
            print(f"{m.name}: {m.path}: {' '.join(m.tests)}")
        return
    chosen = M if args.only is None else [m for m in M if m.name in args.only.split(",") or m.name == args.only]
    if args.keep_baseline and args.only is not None and RESULTS.exists():
        baseline = json.loads(RESULTS.read_text())["baseline"]
    else:
        baseline = check(None, args.timeout)
    print(f"unmutated: {len(baseline['passed'])} passed, {len(baseline['failed'])} failed "
          f"({baseline['wall_s']:.0f} s)", flush=True)  # fmt: skip
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = []
        for r in pool.map(lambda m: check(m, args.timeout), chosen):
            m = r["mutation"]
            print(f"{m.name}: {'caught by ' + str(len(r['failed'])) if r['failed'] else 'NOT CAUGHT'} "
                  f"({r['wall_s']:.0f} s)", flush=True)  # fmt: skip
            results.append(r)
    rows = {
        r["mutation"].name: {
            "name": r["mutation"].name, "path": r["mutation"].path, "old": " ".join(r["mutation"].old.split()),
            "new": " ".join(r["mutation"].new.split()), "failed": r["failed"], "passed": r["passed"],
            "wall_s": r["wall_s"],
        }
        for r in results
    }  # fmt: skip
    if args.only is not None and RESULTS.exists():  # --only: the chosen rows replace theirs, the others are kept
        kept = {m["name"]: m for m in json.loads(RESULTS.read_text())["mutations"]}
        rows = {m.name: rows.get(m.name, kept.get(m.name)) for m in M if m.name in rows or m.name in kept}
    store = {
        "baseline": {"passed": baseline["passed"], "failed": baseline["failed"], "wall_s": baseline["wall_s"]},
        "mutations": list(rows.values()),
    }
    RESULTS.write_text(json.dumps(store, indent=1) + "\n")
    args.out.write_text(render(store["mutations"], store["baseline"]))
    print(f"wrote {RESULTS} and {args.out}")
    if baseline["failed"] or any(not r["failed"] for r in results):
        sys.exit(1)


if __name__ == "__main__":
    main()
