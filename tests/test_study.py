"""Robustness studies (tlw.report.study, tlw.report.scenarios, tlw.report.runner_pool).

References: the corner count is the closed form 2**k; the mass factor is checked against
:func:`tlw.design.sweeps.inflated_mass_kg` (an independent formula of the mass the cylinder
feels); the in-process, process-pool and Dask runs are three executions of the same tasks and
must agree exactly (same arithmetic in every process; the numbers go through JSON, which keeps
a float's repr).
"""

import io
import json
import pickle
import shutil

import numpy as np
import pandas as pd
import pytest

from tlw.design.runner import Scenario
from tlw.design.sweeps import inflated_mass_kg
from tlw.identify.modelfile import GreyBoxModel, save_model
from tlw.plant.params import load_params
from tlw.report.runner_pool import ProgressBar
from tlw.report.study import (MAX_VARIED, RUN_COLUMNS, StudyDefinition, StudyError, StudyResult,
                              plant_for, run_study, scenarios)

SHORT = Scenario(duration_s=1.5, step_m=0.01, step_time_s=0.2)
TINY = StudyDefinition(controllers=("pi", "lqr"), scenario=SHORT,
                       ranges={"mass_factor": (0.5, 2.0), "external_force_N": (-1000.0, 1000.0)},
                       grid={}, n_montecarlo=2, seed=3)


# ---- scenario generation -------------------------------------------------------------------

@pytest.mark.parametrize("k", [0, 1, 2, 3, 5])
def test_corners_are_all_2_to_the_k(k):
    keys = ["mass_factor", "external_force_N", "supply_factor", "friction_factor", "noise_scale"][:k]
    ranges = {key: (0.5, 2.0) for key in keys}
    d = StudyDefinition(ranges=ranges, grid={}, n_montecarlo=0)
    corners = [s for s in scenarios(d) if s.kind == "corner"]
    assert len(corners) == 2 ** k
    # every corner distinct and on the box's vertices
    assert len({tuple(sorted(s.values.items())) for s in corners}) == 2 ** k
    assert all(v in (0.5, 2.0) for s in corners for v in s.values.values())


def test_fixed_range_is_not_a_corner_axis():
    d = StudyDefinition(ranges={"mass_factor": (0.5, 2.0), "noise_scale": (0.0, 0.0)},
                        grid={}, n_montecarlo=1)
    specs = scenarios(d)
    assert d.varied == ("mass_factor",)
    assert [s.kind for s in specs].count("corner") == 2
    assert all(s.values["noise_scale"] == 0.0 for s in specs)


def test_ids_are_stable_and_ordered():
    d = StudyDefinition(ranges={"mass_factor": (0.5, 2.0), "external_force_N": (-1.0, 1.0)},
                        grid={"mass_factor": 3}, n_montecarlo=3, seed=7)
    ids = [s.scenario_id for s in scenarios(d)]
    assert ids == ["nominal", "corner-00", "corner-01", "corner-02", "corner-03",
                   "grid-00", "grid-01", "grid-02", "mc-000", "mc-001", "mc-002"]
    grid = [s.values["mass_factor"] for s in scenarios(d) if s.kind == "grid"]
    assert grid == [0.5, 1.25, 2.0]


def test_montecarlo_reproducible_by_seed_and_prefix_stable():
    def mc(seed, n):
        d = StudyDefinition(ranges={"mass_factor": (0.5, 2.0)}, grid={}, n_montecarlo=n, seed=seed)
        return [(s.scenario_id, dict(s.values), s.seed) for s in scenarios(d) if s.kind == "montecarlo"]

    assert mc(11, 5) == mc(11, 5)
    assert mc(11, 8)[:5] == mc(11, 5)          # draw i does not depend on how many are drawn
    assert mc(12, 5) != mc(11, 5)
    values = [v["mass_factor"] for _, v, _ in mc(11, 50)]
    assert 0.5 <= min(values) and max(values) <= 2.0


def test_identified_draws_from_a_greybox_model_file(tmp_path):
    p = load_params()
    est = {"viscous_friction": 1000.0, "coulomb_friction": 920.0}
    # wide errors on coulomb_friction: draws below zero exist and must be rejected
    std = {"viscous_friction": 50.0, "coulomb_friction": 600.0}
    corr = np.array([[1.0, 0.5], [0.5, 1.0]])
    path = save_model(tmp_path / "gb.json", GreyBoxModel(p, est, std, corr))
    d = StudyDefinition(ranges={}, grid={}, n_montecarlo=200, seed=1, model_file=str(path))
    draws = [s.identified for s in scenarios(d) if s.kind == "montecarlo"]
    assert [s.identified for s in scenarios(d) if s.kind == "montecarlo"] == draws
    assert all(v > 0 for dr in draws for v in dr.values())
    visc = np.array([dr["viscous_friction"] for dr in draws])
    # 200 draws: the sample mean is within 4 standard errors (4 * 50 / sqrt(200) = 14 N s/m)
    assert abs(visc.mean() - 1000.0) < 14.0
    spec = next(s for s in scenarios(d) if s.kind == "montecarlo")
    plant = plant_for(spec, p)
    assert plant.cylinder.viscous_friction_N_s_per_m == spec.identified["viscous_friction"]
    assert plant.cylinder.coulomb_friction_N == spec.identified["coulomb_friction"]


def test_plant_for_applies_each_quantity():
    p = load_params()
    d = StudyDefinition(ranges={"mass_factor": (2.0, 2.0), "external_force_N": (500.0, 500.0),
                                "supply_factor": (0.9, 0.9), "friction_factor": (0.5, 0.5),
                                "noise_scale": (2.0, 2.0)}, grid={}, n_montecarlo=0)
    q = plant_for(scenarios(d)[0], p)
    # rtol 1e-12: the variant's mass is built from the same formula, rounding only
    assert inflated_mass_kg(q) == pytest.approx(2.0 * inflated_mass_kg(p), rel=1e-12)
    assert q.load.external_force_N == 500.0
    assert q.supply.supply_pressure_Pa == pytest.approx(0.9 * p.supply.supply_pressure_Pa, rel=1e-15)
    assert q.cylinder.coulomb_friction_N == 0.5 * p.cylinder.coulomb_friction_N
    assert q.cylinder.viscous_friction_N_s_per_m == 0.5 * p.cylinder.viscous_friction_N_s_per_m
    assert q.stand.position_noise_m == 2.0 * p.stand.position_noise_m


@pytest.mark.parametrize("data, message", [
    ({"ranges": {"mass": [0.5, 2]}}, "unknown quantity 'mass'"),
    ({"ranges": {"mass_factor": [2, 1]}}, "ranges.mass_factor: expected lo <= hi"),
    ({"ranges": {"mass_factor": [0, 1]}}, "expected positive bounds"),
    ({"ranges": {"supply_factor": [1, 2], "supply_pressure_Pa": [1e7, 2e7]}}, "not both"),
    ({"controllers": ["pi", "nope"]}, "unknown controller 'nope'"),
    ({"grid": {"noise_scale": 3}, "ranges": {"mass_factor": [1, 2]}}, "grid.noise_scale"),
    ({"n_montecarlo": -1}, "n_montecarlo: expected an integer >= 0"),
    ({"scenario": {"duration": 2}}, "scenario: unknown key 'duration'"),
    ({"sed": 1}, "study: unknown key 'sed'"),
])
def test_definition_errors_name_the_key(data, message):
    with pytest.raises(StudyError, match=message) as info:
        StudyDefinition.from_dict(data)
    assert "\n" not in str(info.value)


def test_most_varied_quantities_give_64_corners():
    # The exclusive pairs (supply_pressure_Pa / supply_factor, the frictions / friction_factor)
    # leave at most MAX_VARIED = 6 quantities to vary at once.
    ranges = {"mass_factor": (0.5, 2.0), "external_force_N": (-1.0, 1.0),
              "supply_pressure_Pa": (9e6, 1.1e7), "coulomb_friction_N": (0.0, 900.0),
              "viscous_friction_N_s_per_m": (500.0, 2000.0), "noise_scale": (0.0, 2.0)}
    d = StudyDefinition(ranges=ranges, grid={}, n_montecarlo=0)
    assert len(d.varied) == MAX_VARIED
    ids = [s.scenario_id for s in scenarios(d) if s.kind == "corner"]
    assert len(ids) == 64 and ids[-1] == "corner-63"
    with pytest.raises(StudyError, match="'friction_factor' or|or 'friction_factor'"):
        StudyDefinition(ranges={**ranges, "friction_factor": (1.0, 2.0)})


def test_definition_toml_and_pickle_roundtrip(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text('controllers = ["pi"]\nseed = 4\nn_montecarlo = 3\n'
                    '[scenario]\nduration_s = 2.0\nstep_m = 0.005\n'
                    '[ranges]\nmass_factor = [0.5, 2.0]\n[grid]\nmass_factor = 4\n')
    d = StudyDefinition.from_toml(path)
    assert d.scenario.duration_s == 2.0 and d.scenario.step_time_s == 0.2
    again = StudyDefinition.from_dict(d.to_dict())
    assert again.to_dict() == d.to_dict()
    assert pickle.loads(pickle.dumps(d)).to_dict() == d.to_dict()
    specs = scenarios(d)
    assert [s.to_dict() for s in pickle.loads(pickle.dumps(specs))] == [s.to_dict() for s in specs]


def test_progress_bar_text():
    out = io.StringIO()
    bar = ProgressBar(4, stream=out, label="t")
    for _ in range(4):
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[-1].startswith("t [") and "4/4" in lines[-1] and "100%" in lines[-1]
    assert "ETA" in lines[0]


# ---- running -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("local")
    return work, run_study(TINY, workdir=work, n_workers=1, progress=False)


def test_tiny_study_table(local_run):
    _, res = local_run
    runs = res.runs
    assert tuple(runs.columns) == RUN_COLUMNS
    assert len(runs) == 2 * (1 + 4 + 2)
    assert list(runs["controller"].unique()) == ["pi", "lqr"]
    assert not runs["diverged"].any()
    nominal = runs[runs["kind"] == "nominal"]
    assert (nominal["mass_factor"] == 1.0).all() and (nominal["seed"] == 0).all()
    assert set(res.traces) == {"pi", "lqr"}
    assert set(runs["status"]) <= {"settled", "limit_cycle", "end_stop", "diverged", "not_settled"}
    # traces: the nominal and corner runs, and each controller's worst runs of the whole study
    for name in ("pi", "lqr"):
        ids = [t[0] for t in res.traces[name]]
        assert ids[:5] == ["nominal", "corner-00", "corner-01", "corner-02", "corner-03"]
        assert set(res.worst[name]) <= set(ids) and len(res.worst[name]) == 3
        assert set(ids) - set(res.worst[name]) <= {"nominal", "corner-00", "corner-01",
                                                   "corner-02", "corner-03"}
        # the worst run was repeated for its stand-data record and gave the same numbers
        assert res.settings["worst_runs"][name]["reproduced"]
        assert res.worst_records[name].metadata["scenario_id"] == res.worst[name][0]
    assert res.margins["pi"]["phase_margin_deg"] > 0
    s = res.settings
    assert s["definition"] == TINY.to_dict() and "numpy" in s["versions"]
    assert s["seeds"]["scenarios"]["mc-001"] == int(runs.loc[runs.scenario_id == "mc-001", "seed"].iloc[0])
    assert s["execution"]["n_computed"] == 14


def test_pool_run_identical(local_run, tmp_path):
    _, res = local_run
    pooled = run_study(TINY, workdir=tmp_path, n_workers=2, progress=False)
    # exact: the same arithmetic in each process (see the module docstring)
    pd.testing.assert_frame_equal(pooled.runs, res.runs, check_exact=True)
    for name in res.traces:
        for a, b in zip(res.traces[name], pooled.traces[name]):
            assert a[0] == b[0] and np.array_equal(a[2], b[2])


def test_resume_recomputes_only_the_missing_file(local_run, tmp_path):
    work, res = local_run
    shutil.copytree(work, tmp_path / "w")
    work = tmp_path / "w"
    victim = work / "lqr__mc-001.json"
    victim.unlink()
    before = {p.name: p.stat().st_mtime_ns for p in work.iterdir()}
    again = run_study(TINY, workdir=work, n_workers=1, progress=False)
    assert again.settings["execution"]["n_computed"] == 1
    after = {p.name: p.stat().st_mtime_ns for p in work.iterdir()}
    assert set(after) - set(before) == {victim.name}
    assert all(after[k] == v for k, v in before.items())
    pd.testing.assert_frame_equal(again.runs, res.runs, check_exact=True)


def test_foreign_result_files_are_refused(local_run, tmp_path):
    work, _ = local_run
    shutil.copytree(work, tmp_path / "w")
    other = StudyDefinition.from_dict({**TINY.to_dict(), "seed": 4})
    with pytest.raises(StudyError, match="a result of another study"):
        run_study(other, workdir=tmp_path / "w", n_workers=1, progress=False)


def test_json_and_csv(local_run):
    _, res = local_run
    text = res.to_json()
    data = json.loads(text)
    assert len(data["runs"]) == len(res.runs)
    back = StudyResult.from_json(text)
    pd.testing.assert_frame_equal(back.runs, res.runs, check_dtype=False, check_exact=True)
    assert back.margins["pi"]["gain_margin_dB"] == res.margins["pi"]["gain_margin_dB"]
    csv = pd.read_csv(io.StringIO(res.to_csv()))
    # %.17g round-trips a double exactly
    np.testing.assert_array_equal(csv["iae_m_s"].to_numpy(), res.runs["iae_m_s"].to_numpy())


def test_dask_local_cluster_identical(local_run, tmp_path):
    _, res = local_run
    from dask.distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        remote = run_study(TINY, workdir=tmp_path, scheduler=client, progress=False)
        remote_by_address = run_study(TINY, workdir=tmp_path / "addr", scheduler=cluster.scheduler_address,
                                      progress=False)
    pd.testing.assert_frame_equal(remote.runs, res.runs, check_exact=True)
    pd.testing.assert_frame_equal(remote_by_address.runs, res.runs, check_exact=True)
    assert remote.settings["execution"]["mode"] == "dask"
