"""``fbtrack batch``: a campaign of three tiny experiments (two on one day, one its reference
run) on an in-process Dask cluster, with cheap stage fakes (tests/stage_fakes.py): a broken
experiment is reported and the others finish; a re-run does only what changed; the campaign
table; bad campaign files are refused before any work, every problem at once."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
import stage_fakes
from stage_fakes import copy_twin

from fbtrack.batch import plan_cluster, worker_env
from fbtrack.campaign import Campaign
from fbtrack.cli import main
from fbtrack.errors import InputError
from fbtrack.physics import air_density

CAMPAIGN = """
[campaign]
name = "spring"
mcmc = false
require_reference = true

[[day]]
name = "d1"
experiments = ["runs/a"]
reference = ["runs/r"]

[[day]]
name = "d2"
experiments = ["runs/c*"]
reference = ["runs/c-ref"]
"""


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return stage_fakes.twin_template(tmp_path_factory)


def _campaign(template, root: Path, text: str = CAMPAIGN) -> Path:
    copy_twin(template, root / "runs" / "a", name="a")
    copy_twin(template, root / "runs" / "r", name="r", reference="v_T = 4.2\nv_T_sd = 0.1")
    copy_twin(template, root / "runs" / "c", name="c")
    copy_twin(template, root / "runs" / "c-ref", name="c-ref",
              reference="v_T = 4.2\nv_T_sd = 0.1")
    (root / "campaign.toml").write_text(text)
    return root / "campaign.toml"


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def test_campaign_runs_isolates_a_broken_run_and_reruns_only_what_changed(
        template, tmp_path, monkeypatch, client, capsys):
    calls = stage_fakes.install(monkeypatch)
    camp = Campaign.load(_campaign(template, tmp_path))
    assert [(r.name, r.day, r.reference) for r in camp.runs] == [
        ("a", "d1", False), ("r", "d1", True), ("c", "d2", False), ("c-ref", "d2", True)]
    # c's fan log is corrupt: its day's fit fails (the fake fit reads it with the real reader)
    fan_c = tmp_path / "runs" / "c" / "logs" / "fan.csv"
    good = fan_c.read_text()
    fan_c.write_text("time;fan\nnot a log\n")

    # The campaign report is tested in tests/test_campaign_report.py: not drawn here.
    s1 = camp.run(client=client, progress=False, report=False)
    assert s1.report is None and not camp.report_path.exists()
    assert set(s1.failed) == {"c", "c-ref"} and "fan" in s1.failed["c"]
    assert s1.failed["c-ref"] == s1.failed["c"]          # they were fitted together
    stages = {(n, st) for n, st in calls}
    assert ("a+r", "fit-group") in stages and ("c+c-ref", "fit-group") in stages
    assert {st for n, st in calls if n == "a"} == {"calibrate", "sync", "detect", "report"}
    assert ("c", "report") not in stages                 # skipped: its fit failed
    table = pd.read_parquet(camp.table_paths[0])
    assert list(table["experiment"]) == ["a", "r", "c", "c-ref"]
    assert list(table["status"]) == ["ok", "ok", "failed", "failed"]
    assert "fan" in table.loc[2, "error"]
    err = capsys.readouterr().err
    assert "c FAILED" in err and "fit: " in err

    # Fixed: only its day's fit and the two reports run.
    fan_c.write_text(good)
    calls.clear()
    s2 = camp.run(client=client, progress=False, report=False)
    assert s2.failed == {} and sorted(calls) == [("c", "report"), ("c+c-ref", "fit-group"),
                                                 ("c-ref", "report")]
    # Nothing changed: no task (and no cluster would be started).
    calls.clear()
    s3 = Campaign.load(camp.path).run(progress=False, report=False)
    assert calls == [] and s3.n_tasks == 0 and s3.failed == {}
    assert {r.action for r in s3.results} == {"up to date"}

    # a's fan log edited: its day's fit again, and a's report (r's fit came out the same).
    _edit(tmp_path / "runs" / "a" / "logs" / "fan.csv", "32.7", "36.0")
    calls.clear()
    s4 = camp.run(client=client, progress=False, report=False)
    assert sorted(calls) == [("a", "report"), ("a+r", "fit-group")]
    (fit,) = s4.ran("fit")
    assert fit.reason == ("a: out of date (a: logs/fan.csv changed); "
                          "r: out of date (a: logs/fan.csv changed)")

    # The campaign table: the fakes' v_T (2 + fan / 20), its drag characteristic in the
    # environment log's air, and the fit's quality.
    table = pd.read_csv(camp.table_paths[1])
    a = table.set_index("experiment").loc["a"]
    v = 2.0 + 36.0 / 20.0
    assert a["v_T_flaming"] == pytest.approx(v) and a["v_T_flaming_hi90"] == pytest.approx(v + .2)
    assert a["air_density_source"] == "environment log"
    assert 1.0 < a["air_density"] < 1.25
    assert a["CdA_m_flaming"] == pytest.approx(2 * 9.80665 / (a["air_density"] * v * v))
    assert a["CdA_m_flaming_lo90"] < a["CdA_m_flaming"] < a["CdA_m_flaming_hi90"]
    assert a["flaming_s"] == 1.0 and a["glowing_s"] == 2.0 and a["sample"] == 4
    assert a["rms_px_front"] == pytest.approx(0.5) and a["n_noise_assumed"] == 1
    # The same table in both files (CSV reads the sample id "04" as 4, an empty error as NaN).
    pd.testing.assert_frame_equal(pd.read_parquet(camp.table_paths[0]).drop(columns="sample"),
                                  table.drop(columns="sample").assign(
                                      error=table["error"].astype("string").fillna("")),
                                  check_dtype=False)
    assert list(camp.table["experiment"]) == ["a", "r", "c", "c-ref"]


def test_each_run_alone_and_a_failed_detect_keeps_the_day_going(template, tmp_path,
                                                                 monkeypatch, client):
    calls = stage_fakes.install(monkeypatch)
    path = _campaign(template, tmp_path, CAMPAIGN.replace("require_reference = true",
                                                          "require_reference = false"))
    # c's top video is unreadable for the detector: c fails there; its day is fitted
    # without it (c-ref alone).
    real = stage_fakes.FAKES["detect"]

    def detect(p, options, progress):
        if Path(p).parent.name == "c":
            raise InputError("video is not a video", Path(p).parent / "videos" / "top.mp4")
        return real(p, options, progress)

    from dataclasses import replace

    from fbtrack.stages import STAGES

    monkeypatch.setitem(STAGES, "detect", replace(STAGES["detect"], run=detect))
    s = Campaign.load(path).run(client=client, progress=False, report=False)
    assert set(s.failed) == {"c"} and "videos/top.mp4: video is not a video" in s.failed["c"]
    assert ("c-ref", "fit") in calls and ("a+r", "fit-group") in calls
    fit = next(r for r in s.results if r.stage == "fit" and "c-ref" in r.experiments)
    assert "without c" in fit.reason
    # fit = "each": every run fitted alone (a's day fit is out of date for that).
    _edit(path, 'name = "spring"', 'name = "spring"\nfit = "each"')
    calls.clear()
    Campaign.load(path).run(client=client, progress=False, report=False)
    assert ("a", "fit") in calls and ("r", "fit") in calls


def test_bad_campaign_files_are_refused_before_any_work_every_problem_at_once(
        template, tmp_path, monkeypatch, capsys):
    calls = stage_fakes.install(monkeypatch)
    path = _campaign(template, tmp_path)
    copy_twin(template, tmp_path / "runs" / "a2", name="a")      # a second "a"
    path.write_text("""
[campaign]
require_reference = true
fit = "days"
[dask]
n_worker = 2
[[day]]
name = "d1"
experiments = ["runs/a", "runs/missing", "runs/nothing*"]
reference = ["runs/c"]
[[day]]
name = "d2"
experiments = ["runs/a", "runs/a2", "runs/r"]
""")
    with pytest.raises(InputError) as exc:
        Campaign.load(path)
    msg = str(exc.value)
    for fragment in ["unknown key 'dask.n_worker' (did you mean 'dask.n_workers'?)",
                     "campaign.fit must be one of 'day', 'each', got 'days'",
                     "'runs/missing': no experiment there",
                     "'runs/nothing*' matches no experiment",
                     "reference run", "has no [reference] table",
                     "runs/a/experiment.toml is already an experiment of day 'd1'",
                     "has a [reference] table: list it in the day's reference",
                     "day 'd2': no reference run (require_reference = true)",
                     "two experiments named 'a'"]:
        assert fragment in msg, fragment
    assert msg.startswith(f"{path}: ") and calls == []
    assert main(["batch", str(path)]) == 2
    assert "problems:" in capsys.readouterr().err
    assert not (tmp_path / "campaign-results").exists()


def test_a_corrupt_experiment_file_is_reported_not_refused(template, tmp_path, monkeypatch,
                                                           client):
    calls = stage_fakes.install(monkeypatch)
    path = _campaign(template, tmp_path)
    _edit(tmp_path / "runs" / "c" / "experiment.toml", "[videos]", "[vidoes]")
    camp = Campaign.load(path)
    assert "unknown table [vidoes]" in camp.runs[2].error
    s = camp.run(client=client, progress=False, report=False)
    assert set(s.failed) == {"c"} and "vidoes" in s.failed["c"]
    assert ("c-ref", "fit") in calls and ("a", "report") in calls


def test_the_local_cluster_is_sized_to_the_machine():
    big = plan_cluster(cores=16, memory=128 << 30)
    assert (big.n_workers, big.threads_per_worker, big.inner_threads) == (16, 1, 1)
    small = plan_cluster(cores=16, memory=16 << 30)        # 3 GiB a worker: 5 workers
    assert (small.n_workers, small.inner_threads) == (5, 3)
    assert plan_cluster(n_workers=2, cores=16, memory=1 << 40).inner_threads == 8
    assert plan_cluster(cores=1, memory=1 << 30).n_workers == 1
    env = worker_env(1, Path("/c/jax"))
    assert env["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == "1"
    assert env["JAX_COMPILATION_CACHE_DIR"] == "/c/jax"
    assert "intra_op_parallelism_threads=4" in worker_env(4)["XLA_FLAGS"]


def test_drag_characteristic_is_the_drag_balance():
    from fbtrack.campaign import drag_characteristic

    rho = air_density(20.0, 101_325.0, 0.5)
    # A 4 g body with C_d A = 8e-4 m^2 falls at v_T = sqrt(2 m g / (rho C_d A)).
    v = math.sqrt(2 * 0.004 * 9.80665 / (rho * 8e-4))
    assert drag_characteristic(v, rho) == pytest.approx(8e-4 / 0.004, rel=1e-12)
    assert math.isnan(drag_characteristic(float("nan"), rho))


@pytest.mark.slow
def test_a_worker_killed_mid_stage_loses_no_finished_stage(template, tmp_path):
    """One worker process, which dies in the middle of a's detect (after the runner took a's
    lock and marked detect started). Its nanny starts a new worker process, on which Dask runs
    the task again; it breaks the dead worker's lock and redoes detect; nothing finished is
    redone and the campaign completes. (One worker, not two: a new process is the one that
    must break the lock either way, and each worker process costs ~3 CPU s to start: this test
    11.7 -> 8.6 CPU s. The lock and the pending marker are tested fast in
    tests/test_pipeline_failures.py.)"""
    from distributed import Client, LocalCluster

    path = _campaign(template, tmp_path)
    log = tmp_path / "calls.log"
    plugin = stage_fakes.FakesPlugin(str(log), ("a", "detect"), str(tmp_path / "killed"))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as c:
        c.register_plugin(plugin)
        s = Campaign.load(path).run(client=c, progress=False, report=False)
    assert (tmp_path / "killed").exists() and s.failed == {}
    calls = log.read_text().splitlines()
    assert calls.count("a detect") == 2
    assert len(calls) == 4 * 3 + 2 + 4 + 1            # every stage once, a's detect twice
    assert not (tmp_path / "runs" / "a" / "results" / ".lock").exists()
