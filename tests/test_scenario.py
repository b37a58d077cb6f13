"""Scenario files (cei_sumo.runs.scenario): parsing, validation, expansion, seeds. No simulation."""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cei_sumo.runs.scenario import RHO_STREAM, ScenarioError, content_hash, derive_seed, load_scenario
from cei_sumo.sumo.network import default_network

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# -- the shipped scenarios --------------------------------------------------------------------

def test_paper_scenario_is_the_papers_experiment():
    sc = load_scenario(SCENARIOS / "paper.toml")
    assert len(sc.runs) == 900
    assert sc.grid == (("through.gap_m", (20, 30, 40)), ("merge.dv_kmh", (20, 30, 40)))
    cells = [(r.config.gap_m, r.config.dv_kmh) for r in sc.runs[::100]]
    assert cells == [(g, dv) for g in (20, 30, 40) for dv in (20, 30, 40)]  # first key slowest
    assert [r.repetition for r in sc.runs[:100]] == list(range(100))  # repetitions innermost
    for r in sc.runs:
        c = r.config
        assert (c.merge_controller, c.through_controller) == ("cei", "cei")
        assert c.merge_distance_to_end_m == 130.0 and c.through_speed_mps == 27.8 and c.step_s == 0.02
        assert c.jitter_m("merge") == c.jitter_m("through") == 0.1
    rho_m = [r.config.rho_merge for r in sc.runs]
    rho_t = [r.config.rho_through for r in sc.runs]
    assert statistics.mean(rho_m) == pytest.approx(0.625, abs=0.002)
    assert statistics.stdev(rho_m) == pytest.approx(0.01, rel=0.1)
    assert statistics.mean(rho_t) == pytest.approx(0.65, abs=0.002)
    assert statistics.stdev(rho_t) == pytest.approx(0.01, rel=0.1)
    assert len({r.config.seed for r in sc.runs}) == 900
    assert sc.runs[407].run_id == "c04_gap30_dv30_r007"


@pytest.mark.parametrize("name, n_runs, controller", [
    ("smoke", 4, "cei"),
    ("baseline-lc2013", 9, "sumo:LC2013"),
    ("baseline-sl2015", 9, "sumo:SL2015"),
    ("keep-lane", 120, "keep-lane"),
])
def test_shipped_scenarios_load(name, n_runs, controller):
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    assert len(sc.runs) == n_runs
    assert {r.config.merge_controller for r in sc.runs} == {controller}


def test_baselines_share_the_papers_seeds_and_cells():
    paper = load_scenario(SCENARIOS / "paper.toml")
    lc = load_scenario(SCENARIOS / "baseline-lc2013.toml")
    by_id = {r.run_id: r for r in paper.runs}
    for r in lc.runs:
        twin = by_id[r.run_id]
        assert (r.config.gap_m, r.config.dv_kmh, r.config.seed) == (twin.config.gap_m, twin.config.dv_kmh,
                                                                    twin.config.seed)


def test_choosing_a_solver_gives_its_caps_and_tolerance_unless_set():
    from cei_sumo.params import SOLVER_DEFAULTS, DriverParams, override

    fatrop = override(DriverParams(), {"planner": {"solver": "fatrop"}}).planner
    assert {k: getattr(fatrop, k) for k in SOLVER_DEFAULTS["fatrop"]} == SOLVER_DEFAULTS["fatrop"]
    assert {k: getattr(DriverParams().planner, k) for k in SOLVER_DEFAULTS["ipopt"]} == SOLVER_DEFAULTS["ipopt"]
    mixed = override(DriverParams(), {"planner": {"max_iter": 50}})
    mixed = override(mixed, {"planner": {"solver": "fatrop", "tol": 1e-6}}).planner
    assert (mixed.max_iter, mixed.first_max_iter, mixed.tol) == (50, SOLVER_DEFAULTS["fatrop"]["first_max_iter"], 1e-6)
    back = override(DriverParams(), {"planner": {"solver": "fatrop"}})
    assert override(back, {"planner": {"solver": "ipopt"}}).planner == DriverParams().planner


def test_converged_paper_scenario_is_the_papers_runs_with_fatrop_at_0_6_rho():
    paper = load_scenario(SCENARIOS / "paper.toml")
    conv = load_scenario(SCENARIOS / "paper-converged.toml")
    assert [r.run_id for r in conv.runs] == [r.run_id for r in paper.runs]
    for r, twin in zip(conv.runs, paper.runs):
        assert (r.config.gap_m, r.config.dv_kmh, r.config.seed, r.config.rho_merge, r.config.rho_through) == (
            twin.config.gap_m, twin.config.dv_kmh, twin.config.seed, twin.config.rho_merge, twin.config.rho_through)
    for role in ("merge", "through"):
        pp = conv.runs[0].config.driver_params(role).planner
        assert (pp.solver, pp.constraint_fraction, pp.first_max_iter, pp.max_iter, pp.retry_max_iter, pp.tol,
                pp.unconverged_fallback, pp.objective_scale) == ("fatrop", 0.6, 300, 100, 20, 1e-4, True, 1.0)


def test_paper_scenario_drivers_plan_converged_optima_with_ipopt_at_its_own_barrier_and_the_ou_noise():
    from cei_sumo.params import IPOPT_NLP, DriverParams
    from cei_sumo.params import thaw
    from cei_sumo.analysis import optimality

    paper = load_scenario(SCENARIOS / "paper.toml")
    for role in ("merge", "through"):
        table = thaw(getattr(paper.runs[0].config, f"{role}_params"))["planner"]
        # pinned in the file, so that the committed batch does not move with the solver's defaults
        assert (table["solver"], table["mu_strategy"], table["tol"], table["early_stop"]) == ("ipopt", "monotone", 1e-9, False)
        assert (table["first_max_iter"], table["max_iter"], table["retry_max_iter"]) == (1000, 1000, 1000)
        pp = paper.runs[0].config.driver_params(role).planner
        # IPOPT at its own barrier (the optimality reference's solver), a notch looser than the reference
        assert all(getattr(pp, k) == v for k, v in IPOPT_NLP.items())
        assert pp.tol > optimality.reference_tol(pp.tol) == optimality.REFERENCE_IPOPT["tol"]
        # the barrier driven to the cost's precision (round twelve); the reference's bound is 1e-13
        assert table["complementarity_tol"] == pp.complementarity_tol == 1e-12
        assert optimality.reference_complementarity_tol(pp.complementarity_tol) == 1e-13
        assert (pp.unconverged_fallback, pp.constraint_fraction, pp.best_of_guesses, pp.reconsider_on_risk,
                pp.retry_delay_s) == (False, 0.6, True, True, 0.1)
        comm = paper.runs[0].config.driver_params(role).communication
        assert (comm.noise, comm.ou_reversion_per_s, comm.alpha_v, comm.alpha_a) == ("ou", 0.5, 0.3, 0.1)
    # the single runs and the plugin keep the early-stopped IPOPT planner and the printed Wiener noise
    assert DriverParams().planner.solver == "ipopt" and DriverParams().planner.early_stop is True
    assert DriverParams().communication.noise == "wiener"


# -- expansion, run ids, seeds ----------------------------------------------------------------

def test_run_ids_sort_in_expansion_order_and_are_unique():
    sc = load_scenario(SCENARIOS / "paper.toml")
    ids = [r.run_id for r in sc.runs]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert [r.index for r in sc.runs] == list(range(900))


def test_seeds_and_rho_derive_from_master_seed_cell_and_repetition_only(tmp_path):
    text = """
seed = 42
repetitions = {reps}
[grid]
"through.gap_m" = [20, 30]
[merge]
rho = {{ distribution = "normal", mean = 0.6, sd = 0.02 }}
[through]
rho = {{ distribution = "uniform", low = 0.6, high = 0.7 }}
"""
    big = load_scenario(write(tmp_path, text.format(reps=10), "big.toml"))
    small = load_scenario(write(tmp_path, text.format(reps=3), "small.toml"))
    by_id = {r.run_id: r for r in big.runs}
    for r in small.runs:  # fewer repetitions: the same first runs, bit for bit
        assert r.config == by_id[r.run_id].config
    for r in big.runs:
        assert r.config.seed == derive_seed(42, r.cell, r.repetition)
        rng = np.random.default_rng(np.random.SeedSequence(r.config.seed, spawn_key=(RHO_STREAM, 0)))
        assert r.config.rho_merge == rng.normal(0.6, 0.02)
        rng = np.random.default_rng(np.random.SeedSequence(r.config.seed, spawn_key=(RHO_STREAM, 1)))
        assert r.config.rho_through == rng.uniform(0.6, 0.7)
        assert 0.6 <= r.config.rho_through <= 0.7
    other = load_scenario(write(tmp_path, text.format(reps=3).replace("seed = 42", "seed = 43"), "o.toml"))
    assert {r.config.seed for r in other.runs}.isdisjoint({r.config.seed for r in small.runs})


def test_no_grid_constant_rho_and_labels(tmp_path):
    sc = load_scenario(write(tmp_path, "repetitions = 2\n[merge]\nrho = 0.6\n"))
    assert [r.run_id for r in sc.runs] == ["c00_r000", "c00_r001"]
    assert {r.config.rho_merge for r in sc.runs} == {0.6}
    assert {r.config.rho_through for r in sc.runs} == {0.65}  # default


def test_cell_labels(tmp_path):
    sc = load_scenario(write(tmp_path, """
[grid]
"merge.rho" = [0.6]
"through.rho" = [0.7]
"merge.dv_kmh" = [-5.5]
"through.controller" = ["sumo:LC2013"]
[merge]
controller = "sumo:LC2013"
"""))
    assert sc.runs[0].run_id == "c00_merge-rho0p6_through-rho0p7_dvm5p5_controllersumo-LC2013_r000"


def test_grid_over_controller_pairs_shares_seeds_across_pairs(tmp_path):
    sc = load_scenario(write(tmp_path, """
seed = 5
repetitions = 2
[grid]
"through.gap_m" = [20, 40]
pair = ["cei/cei", "sumo:LC2013/keep-lane", "keep-lane/sumo:SL2015"]
"""))
    assert [r.run_id for r in sc.runs[:4]] == ["c00_gap20_paircei-cei_r000", "c00_gap20_paircei-cei_r001",
                                               "c01_gap20_pairLC2013-keep-lane_r000",
                                               "c01_gap20_pairLC2013-keep-lane_r001"]
    assert [(r.config.merge_controller, r.config.through_controller) for r in sc.runs[::2]] == [
        ("cei", "cei"), ("sumo:LC2013", "keep-lane"), ("keep-lane", "sumo:SL2015")] * 2
    assert [r.condition for r in sc.runs[::2]] == [0, 0, 0, 1, 1, 1]
    for r in sc.runs:  # the seed comes from (condition, repetition): the pair does not enter it
        assert r.config.seed == derive_seed(5, r.condition, r.repetition)
    assert len({r.config.seed for r in sc.runs}) == 4
    assert sc.runs[2].parameters()["grid.pair"] == "sumo:LC2013/keep-lane"
    assert sc.runs[2].parameters()["condition"] == 0


def test_grid_over_nested_overrides_in_dotted_form(tmp_path):
    sc = load_scenario(write(tmp_path, """
[grid]
through.vtype.lcCooperative = [0.0, 1.0]
merge.cei.belief.comfortable_accel_mps2 = [0.5, 1.5]
[through]
controller = "sumo:LC2013"
"""))
    assert len(sc.runs) == 4
    last = sc.runs[-1].config
    assert dict(last.through_vtype) == {"lcCooperative": 1.0}
    assert last.driver_params("merge").belief.comfortable_accel_mps2 == 1.5
    assert sc.runs[-1].parameters()["grid.through.vtype.lcCooperative"] == 1.0


def test_overrides_and_alternative_initial_states(tmp_path):
    (tmp_path / "net").mkdir()
    shutil.copy(default_network(), tmp_path / "net" / "m.net.xml")  # relative to the scenario file
    sc = load_scenario(write(tmp_path, """
network = "net/m.net.xml"
[merge]
controller = "keep-lane"
distance_to_end_m = 100
speed_mps = 20.0
lane_change_at_y_m = 230
lateral_jitter_m = 0.0
[merge.cei]
belief = { comfortable_accel_mps2 = 1.2 }
planner = { max_iter = 80 }
[through]
controller = "sumo:SL2015"
distance_to_end_m = 144.4
speed_mps = 25.0
[through.vtype]
lcAssertive = 1.5
tau = 0.8
[sumo]
lateral_resolution_m = 0.4
"""))
    c = sc.runs[0].config
    assert c.network == str((tmp_path / "net" / "m.net.xml").resolve())
    assert c.gap_m == pytest.approx(40.0) and c.dv_kmh == pytest.approx(18.0)
    assert c.merge_distance_to_end_m == 100 and c.through_speed_mps == 25.0
    assert c.scripted_lane_change_y_m == 230 and c.jitter_m("merge") == 0.0 and c.jitter_m("through") == 0.1
    p = c.driver_params("merge")
    assert p.belief.comfortable_accel_mps2 == 1.2 and p.planner.max_iter == 80
    assert dict(c.through_vtype) == {"lcAssertive": 1.5, "tau": 0.8}
    assert c.sumo_lateral_resolution_m == 0.4


def test_content_hash_ignores_comments_and_layout(tmp_path):
    a = load_scenario(write(tmp_path, "seed = 1\n[merge]\nrho = 0.6\n", "a.toml"))
    b = load_scenario(write(tmp_path, "# a comment\nseed   = 1\n\n[merge]\nrho = 0.6   # x\n", "b.toml"))
    c = load_scenario(write(tmp_path, "seed = 1\n[merge]\nrho = 0.61\n", "c.toml"))
    assert a.sha256 == b.sha256 == content_hash({"seed": 1, "merge": {"rho": 0.6}})
    assert c.sha256 != a.sha256


# -- validation: one line naming the file, the key path and the value --------------------------

BAD = [
    ('seed = 1\n[merge]\nrho = { distribution = "normal", mean = 0.6, sd = "abc" }\n',
     "merge.rho.sd: expected a number >= 0, got 'abc'"),
    ("seed = 1\n[merge\nx = 1\n", "TOML syntax error: Expected ']' at the end of a table declaration (at line 2"),
    ('network = "nope.net.xml"\n', "network: no such file: "),
    ('[merge]\ncontroler = "cei"\n', "merge.controler: unknown key (did you mean 'controller'?"),
    ('[merge]\ncontroller = "CEI"\n', "merge.controller: expected one of cei, keep-lane, sumo:LC2013, sumo:SL2015, got 'CEI'"),
    ("sed = 1\n", "sed: unknown key (did you mean 'seed'?"),
    ('seed = "1"\n', "seed: expected an integer >= 0, got '1'"),
    ("seed = -1\n", "seed: expected an integer >= 0, got -1"),
    ("repetitions = 0\n", "repetitions: expected an integer >= 1, got 0"),
    ("repetitions = 2.5\n", "repetitions: expected an integer >= 1, got 2.5"),
    ("step_s = 0.5\n", "step_s: expected a number in (0, 0.1], got 0.5"),
    ("max_time_s = true\n", "max_time_s: expected a number > 0, got True"),
    ('[grid]\n"through.gap_m" = [20, -5]\n', "grid.through.gap_m[1]: expected a number >= 0, got -5"),
    ('[grid]\n"through.gap_m" = 20\n', "grid.through.gap_m: expected a list of values, got 20"),
    ('[grid]\n"through.gap_m" = []\n', "grid.through.gap_m: expected a non-empty list of values, got []"),
    ('[grid]\n"through.gapp" = [1]\n', "grid.through.gapp[0]: unknown key (did you mean 'gap_m'?"),
    ('[grid]\n"seed" = [1, 2]\n', "grid.seed: cannot be varied in a grid"),
    ("[merge.cei]\nbelief = { comfortable_accel_mps2 = 'x' }\n",
     "merge.cei.belief.comfortable_accel_mps2: expected a number, got 'x'"),
    ("[merge.cei]\nbelieff = { comfortable_accel_mps2 = 1 }\n", "merge.cei.belieff: unknown parameter"),
    ("[merge.cei]\nplanner = { solver = 'snopt' }\n",
     "merge.cei.planner.solver: expected one of 'ipopt', 'fatrop', got 'snopt'"),
    ("[through.cei]\nrho = 0.5\n", "through.cei.rho: cannot be overridden here (set it with through.rho)"),
    ("[through]\ngap_m = 200\n", "through.gap_m: the through vehicle would start with its rear at y = -36.6 m"),
    ("[through]\ngap_m = 20\ndistance_to_end_m = 160\n", "through.distance_to_end_m: give either"),
    ("[merge]\ndistance_to_end_m = 400\n", "merge.distance_to_end_m: expected a number in (0, 297.8], got 400"),
    ("[merge]\ndv_kmh = 200\n", "merge.dv_kmh: expected a number < 100.08, got 200"),
    ("[merge]\nspeed_mps = 20\ndv_kmh = 10\n", "merge.speed_mps: give either merge.dv_kmh or merge.speed_mps"),
    ("[merge]\nlateral_jitter_m = 1.0\n", "merge.lateral_jitter_m: expected a number in [0, 1), got 1.0"),
    ("[merge]\nrho = 1.5\n", "merge.rho: expected a number in (0, 1], got 1.5"),
    ("[merge]\nrho = 'high'\n", "merge.rho: expected a number in (0, 1] or a distribution table, got 'high'"),
    ('[merge]\nrho = { distribution = "beta", a = 1 }\n', "merge.rho.distribution: expected 'normal' or 'uniform', got 'beta'"),
    ('[merge]\nrho = { distribution = "normal", mean = 0.6 }\n', "merge.rho.sd: missing"),
    ('[merge]\nrho = { distribution = "normal", mean = 0.6, sd = 0.1, sigma = 1 }\n', "merge.rho.sigma: unknown key"),
    ('[merge]\nrho = { distribution = "uniform", low = 0.7, high = 0.6 }\n',
     "merge.rho.high: expected a number in [0.7, 1], got 0.6"),
    ("[through.vtype]\nlcCooperatve = 1\n", "through.vtype.lcCooperatve: unknown SUMO vType attribute (did you mean lcCooperative"),
    ("[through.vtype]\nlength = 5\n", "through.vtype.length: cannot be overridden"),
    ("[through.vtype]\ntau = -1\n", "through.vtype.tau: expected a number >= 0, got -1"),
    ('[merge]\ncontroller = "sumo:LC2013"\n[through]\ncontroller = "sumo:SL2015"\n',
     "through.controller: sumo:LC2013 and sumo:SL2015 cannot share one run"),
    ("[sumo]\nlateral_resolution = 0.8\n", "sumo.lateral_resolution: unknown key (did you mean 'lateral_resolution_m'?"),
    ("merge = 3\n", "merge: expected a table, got 3"),
    ('pair = "cei"\n', "pair: expected '<merge controller>/<through controller>', got 'cei'"),
    ('pair = "cei/sumo:IDM"\n', "pair: expected one of cei, keep-lane, sumo:LC2013, sumo:SL2015, got 'sumo:IDM'"),
    ('pair = "cei/cei"\n[through]\ncontroller = "cei"\n', "pair: give either pair or through.controller, not both"),
    ('[grid]\npair = ["cei/cei", "sumo:SL2015/sumo:LC2013"]\n',
     "grid.pair[1]: sumo:LC2013 and sumo:SL2015 cannot share one run"),
    # model parameters out of their range (params.LIMITS): rejected when read, not a failed run
    ("[merge.cei]\nplanner = { tol = -1.0 }\n", "merge.cei.planner.tol: expected a number > 0, got -1.0"),
    ("[through.cei]\nplanner = { max_iter = 0 }\n", "through.cei.planner.max_iter: expected an integer >= 1, got 0"),
    ("[merge.cei]\nplanner = { constraint_fraction = 1.5 }\n",
     "merge.cei.planner.constraint_fraction: expected a number in (0, 1], got 1.5"),
    ("[merge.cei]\nvehicle = { length_m = 0 }\n", "merge.cei.vehicle.length_m: expected a number > 0, got 0.0"),
    ("[merge.cei]\nplanner.weights = { speed = -1 }\n",
     "merge.cei.planner.weights.speed: expected a number >= 0, got -1.0"),
    ("[merge.cei]\ncommunication = { alpha_v = -0.3 }\n",
     "merge.cei.communication.alpha_v: expected a number >= 0, got -0.3"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_scenarios_give_one_line_naming_file_key_and_value(tmp_path, text, message):
    path = write(tmp_path, text, "x.toml")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    line = str(err.value)
    assert "\n" not in line
    assert line.startswith(f"{path}: ")
    assert message in line


def test_missing_or_broken_network_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"x\.toml: no such file"):
        load_scenario(tmp_path / "x.toml")
    (tmp_path / "broken.net.xml").write_text("<net><edge")
    with pytest.raises(ScenarioError, match=r"network: .*broken\.net\.xml: cannot read as a SUMO network"):
        load_scenario(write(tmp_path, 'network = "broken.net.xml"\n'))


def test_cli_reports_bad_scenario_in_one_line_with_exit_code_2(tmp_path):
    path = write(tmp_path, '[merge]\nrho = { distribution = "normal", mean = 0.6, sd = "abc" }\n', "x.toml")
    cmd = [sys.executable, "-m", "cei_sumo.cli", "batch", str(path), "--out", str(tmp_path / "out")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"cei-sumo: error: {path}: merge.rho.sd: expected a number >= 0, got 'abc'"
    assert not (tmp_path / "out").exists()
    debug = subprocess.run([sys.executable, "-m", "cei_sumo.cli", "--debug", *cmd[3:]], capture_output=True,
                           text=True, timeout=120)
    assert debug.returncode != 0 and "Traceback" in debug.stderr


def test_the_documented_example_is_a_valid_scenario(tmp_path):
    page = REPO / "docs" / "reference" / "scenario-format.md"
    section = page.read_text().split("## Run scenarios", 1)[-1]
    example = section.split("```toml\n", 1)[1].split("```", 1)[0]
    sc = load_scenario(write(tmp_path, example, "example.toml"))
    assert len(sc.runs) == 900
    c = sc.runs[0].config
    assert c.driver_params("merge").belief.comfortable_accel_mps2 == 1.2
    assert dict(c.through_vtype) == {"lcCooperative": 1.0}


def test_parameter_classes_reject_values_outside_their_limits_when_built():
    from cei_sumo.params import SOLVER_DEFAULTS, DriverParams, PlannerParams, VehicleParams
    with pytest.raises(ValueError, match=r"PlannerParams.tol: expected a number > 0, got -1"):
        PlannerParams(tol=-1.0)
    with pytest.raises(ValueError, match=r"VehicleParams.max_steer_rad: expected a number in \(0, 1.5708\]"):
        VehicleParams(max_steer_rad=2.0)
    with pytest.raises(ValueError, match=r"DriverParams.rho"):
        DriverParams(rho=0.0)
    # the solver's defaults fill unset fields before the check
    assert PlannerParams(solver="fatrop").tol == SOLVER_DEFAULTS["fatrop"]["tol"] == 1e-10

