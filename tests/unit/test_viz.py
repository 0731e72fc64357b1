"""rerun recordings of plans and flights, read back from real .rrd files (rerun.chunk.RrdReader)."""

import subprocess
import sys

import numpy as np
import pytest

from planner.errors import InputError
from planner.scenario import Scenario

from mecflight.planning import plan as plan_mission
from mecflight.cli import main
from mecflight.viz import (
    TRAIL_SEGMENT_POINTS, USER_LOCAL_COLOR, NullRecorder, Recorder, RecorderError, make_recorder, parse_sink,
    plan_series, uav_color, view_plan,
)
from tests.support.rrd import read_rrd

ATOL_M = 1e-3  # rerun stores positions as float32: ~2e-4 m at 2.5 km


def rgba(color):
    r, g, b = color
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


@pytest.fixture(scope="module")
def small_plan():
    """A jtoratc plan that offloads: 2 UAVs, 4 users, 20 slots of 2 s (about 0.1 s to plan)."""
    sc = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, users={"count": 4})
    plan = plan_mission(sc, "jtoratc", 0)
    assert plan.decisions.offload.any()
    return plan


@pytest.fixture(scope="module")
def local_plan():
    return plan_mission(None, "local", 0)


# ------------------------------------------------------------------ sinks


def test_parse_sink_accepts_the_three_forms(tmp_path):
    assert parse_sink("spawn").kind == "spawn"
    assert parse_sink("serve").kind == "serve"
    spec = parse_sink(f"save:{tmp_path}/x.rrd")
    assert spec.kind == "save" and spec.path == tmp_path / "x.rrd"
    assert str(spec) == f"save:{tmp_path}/x.rrd"


@pytest.mark.parametrize("spec, problem", [
    ("bogus", "expected spawn, serve or save:PATH.rrd"),
    ("save:", "needs a path"),
    ("save:out.txt", "must end in .rrd"),
    ("save:/no/such/dir/x.rrd", "does not exist"),
])
def test_parse_sink_rejects_bad_specs_with_one_line(spec, problem):
    with pytest.raises(InputError) as err:
        parse_sink(spec)
    assert problem in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("rerun: ")  # the parameter; `--rerun` on the command line (mecflight.cli)


@pytest.mark.xdist_group("rerun_default_port")  # a serving test elsewhere would hold the port it looks at
def test_spawn_without_a_display_is_a_clear_input_error(monkeypatch):
    from mecflight import viz

    if viz.sinks.listening(viz.DEFAULT_GRPC_PORT):
        pytest.skip("a rerun viewer is already listening on 9876; spawn would reuse it")
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    with pytest.raises(InputError) as err:
        make_recorder("spawn")
    assert "no display" in str(err.value) and "--rerun serve" in str(err.value) and "save:PATH.rrd" in str(err.value)


# ------------------------------------------------------------------ the null recorder


def test_null_recorder_is_a_no_op():
    rec = make_recorder(None)
    assert type(rec) is NullRecorder and not rec.enabled and rec.url is None
    with rec:
        assert rec.log_setpoint(0, 0.0, (1, 2, 3)) is None
        rec.log_flown(0, 0.0, (1, 2, 3))
        rec.log_tracking_error(0, 0.0, 1.0)
        rec.log_link(0, 1, 0.0)
        rec.log_link(0, None, 0.0)
        rec.log_queue(0, 0.0, 3)
        rec.log_metric("anything", 0.0, 1.0)
        rec.log_event(0.0, "x")
        rec.log_setpoint_track(0, np.zeros(2), np.zeros((2, 3)))
        rec.flush()
        rec.wait()


def test_without_a_sink_rerun_is_never_imported():
    code = ("import sys; import mecflight.cli, mecflight.viz as v; r = v.make_recorder(None); "
            "r.log_flown(0, 0.0, (0, 0, 0)); r.close(); assert 'rerun' not in sys.modules, 'imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


# ------------------------------------------------------------------ plan series


def test_plan_series_sum_to_the_plan_metrics(small_plan):
    s = plan_series(small_plan)
    n_uav, n_slot = small_plan.decisions.pos_m.shape[:2]
    assert s.t_s.shape == (n_slot,) and s.uav_energy_j.shape == (n_slot, n_uav)
    assert s.delay_s.sum() == pytest.approx(small_plan.metrics.delay_s, rel=1e-12)
    assert s.uav_energy_j.sum() == pytest.approx(small_plan.metrics.uav_energy_j, rel=1e-12)
    assert s.offloaded_bits.sum() == pytest.approx(small_plan.metrics.offloaded_bits, rel=1e-12)
    assert np.allclose(s.pos_xyz_m[..., :2], small_plan.decisions.pos_m)
    assert np.all(s.pos_xyz_m[..., 2] == small_plan.scenario.uav.altitude_m)
    off = small_plan.decisions.offload
    n, u, m = np.nonzero(off)
    assert np.array_equal(s.serving[n, u], m)
    assert np.all(s.serving[~off.any(axis=2)] < 0)


# ------------------------------------------------------------------ plan view recordings


def test_plan_view_recording_reads_back(small_plan, tmp_path):
    path = tmp_path / "plan.rrd"
    view_plan(small_plan, f"save:{path}").close()
    data = read_rrd(path)
    sc = small_plan.scenario
    n_uav, n_user, n_slot = sc.uav.count, sc.users.count, sc.time.n_slots
    series = plan_series(small_plan)

    for p in ["world", "world/area", "plan/summary", "metrics/delay_s", "metrics/uav_energy_j",
              "metrics/offloaded_bits", "metrics/objective"]:
        assert p in data, p
    outline = np.array(data["world/area"].static["LineStrips3D:strips"][0])
    assert np.allclose(outline[:, :2].max(axis=0), [sc.area.size_x_m, sc.area.size_y_m])

    for m in range(n_uav):
        strip = np.array(data[f"world/uav/{m}/plan"].static["LineStrips3D:strips"][0])
        assert strip.shape == (n_slot, 3)
        assert np.allclose(strip[:, :2], small_plan.decisions.pos_m[m], atol=ATOL_M)
        assert np.allclose(strip[:, 2], sc.uav.altitude_m)
        planned = data[f"world/uav/{m}/planned"]
        assert planned.n_rows() == n_slot
        assert np.allclose(planned.times["mission_time"], np.arange(n_slot) * sc.time.slot_s)
    for metric in ("delay_s", "uav_energy_j", "offloaded_bits"):
        assert data[f"metrics/{metric}"].n_rows() == n_slot
    energy = data["metrics/uav_energy_j"].rows["mission_time"]["Scalars:scalars"]
    assert np.allclose(np.array(energy), series.uav_energy_j)
    delay = np.array(data["metrics/delay_s"].rows["mission_time"]["Scalars:scalars"]).ravel()
    assert np.allclose(delay, series.delay_s)
    objective = data["metrics/objective"]
    assert objective.n_rows("iteration") == len(small_plan.history["objective"])
    assert np.allclose(np.ravel(objective.rows["iteration"]["Scalars:scalars"]), small_plan.history["objective"])
    bars = data["plan/objective_per_iteration"].static["BarChart:values"][0]["buffer"]  # a tensor
    assert np.allclose(np.ravel(bars), small_plan.history["objective"])  # the same history, timeline-free

    for u in range(n_user):
        user = data[f"world/users/{u}"]
        assert np.allclose(user.static["Points3D:positions"][0][:2], small_plan.instance.user_pos_m[u], atol=ATOL_M)
        assert user.n_rows() == n_slot
        links = data[f"world/links/{u}"]
        assert links.n_rows() == n_slot
        strips = links.rows["mission_time"]["LineStrips3D:strips"]
        colors = user.rows["mission_time"]["Points3D:colors"]
        for n in range(n_slot):
            m = series.serving[n, u]
            if m >= 0:
                line = np.array(strips[n][0])
                assert np.allclose(line[0], series.user_xyz_m[u], atol=ATOL_M)
                assert np.allclose(line[1], series.pos_xyz_m[m, n], atol=ATOL_M)
                assert colors[n] == [rgba(uav_color(m))]
            else:
                assert strips[n] == []
    # the plan view carries no live entities
    assert not any(p.endswith(("/flown", "/setpoint")) for p in data)


def test_plan_view_recording_carries_its_blueprint(small_plan, tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "plan.rrd"
    view_plan(small_plan, f"save:{path}").close()
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1
    assert reader.blueprints()[0].application_id == reader.recordings()[0].application_id == "mecflight"


def test_all_local_plan_has_empty_links(local_plan, tmp_path):
    path = tmp_path / "local.rrd"
    view_plan(local_plan, f"save:{path}").close()
    data = read_rrd(path)
    n_slot = local_plan.scenario.time.n_slots
    for u in range(local_plan.scenario.users.count):
        links = data[f"world/links/{u}"]
        assert links.n_rows() == n_slot
        assert all(row == [] for row in links.rows["mission_time"]["LineStrips3D:strips"])
        assert data[f"world/users/{u}"].rows["mission_time"]["Points3D:colors"][0] == [rgba(USER_LOCAL_COLOR)]


# ------------------------------------------------------------------ flight recordings


class StepClock:
    """A wall clock for the recorder that the test advances."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


@pytest.mark.parametrize("flush_interval_s, batch_rows", [(0.25, 2048), (0.05, 7), (1e9, 10**9)],
                         ids=["every-0.25s", "tiny-batches", "only-at-close"])
def test_synthetic_flight_reads_back(small_plan, tmp_path, flush_interval_s, batch_rows):
    """What lands in the file does not depend on when the recorder flushes."""
    sc = small_plan.scenario
    rate_hz, duration_s, altitude = 20.0, 30.0, sc.uav.altitude_m
    times = np.arange(int(duration_s * rate_hz)) / rate_hz
    clock = StepClock()
    path = tmp_path / "flight.rrd"
    rec = make_recorder(f"save:{path}", layout="flight", clock=clock, flush_interval_s=flush_interval_s,
                        batch_rows=batch_rows)
    assert isinstance(rec, Recorder) and rec.enabled
    rec.log_plan(small_plan, planned_links=False)
    rng = np.random.default_rng(1)
    logged = {m: {"sp": [], "fl": []} for m in range(sc.uav.count)}
    queue_t = []
    for k, t in enumerate(times):
        clock.now = t  # the recorder's wall clock runs with the mission
        slot = min(int(t // sc.time.slot_s), sc.time.n_slots - 1)
        for m in range(sc.uav.count):
            sp = np.array([*small_plan.decisions.pos_m[m, slot], altitude])
            fl = sp + rng.normal(0, 2.0, 3)
            rec.log_setpoint(m, t, sp)
            sp[:] = np.nan  # the recorder must have copied the caller's array
            rec.log_flown(m, t, fl)
            rec.log_tracking_error(m, t, float(np.linalg.norm(fl - logged[m]["sp"][-1]) if logged[m]["sp"] else 0.0))
            logged[m]["sp"].append(np.array([*small_plan.decisions.pos_m[m, slot], altitude]))
            logged[m]["fl"].append(fl)
        if k % 10 == 0:
            rec.log_queue(1, t, k // 10 % 4)
            rec.log_metric("dispatch/done_tasks", t, k // 10)
            queue_t.append(t)
        if k == 40:
            rec.log_link(0, 1, t)   # user 0 uploads to UAV 1 for 2 s
            rec.log_link(2, 0, t)   # user 2 uploads to UAV 0 ...
        if k == 80:
            rec.log_link(0, None, t)
        if k == 41:
            rec.log_link(2, None, t)  # ... for one sample
        if k == 3:
            rec.log_event(t, "UAV 0: OFFBOARD")
    rec.close()

    data = read_rrd(path)
    n = times.size
    for m in range(sc.uav.count):
        flown, setpoint = data[f"world/uav/{m}/flown"], data[f"world/uav/{m}/setpoint"]
        assert flown.n_rows() == setpoint.n_rows() == n
        assert np.allclose(flown.times["mission_time"], times)
        assert np.allclose(np.array(flown.rows["mission_time"]["Points3D:positions"])[:, 0], logged[m]["fl"], atol=ATOL_M)
        assert np.allclose(np.array(setpoint.rows["mission_time"]["Points3D:positions"])[:, 0], logged[m]["sp"],
                           atol=ATOL_M)
        assert data[f"metrics/tracking_error_m/{m}"].n_rows() == n
        assert data[f"world/uav/{m}/plan"].static  # the plan is there too
        # the trail's segments, last row each, stitched end to start, are the flown path
        segments = sorted((int(p.rsplit("/", 1)[1]), e) for p, e in data.items()
                          if p.startswith(f"world/uav/{m}/flown_trail/"))
        assert len(segments) == int(np.ceil((n - 1) / (TRAIL_SEGMENT_POINTS - 1)))
        pieces = [np.array(e.rows["mission_time"]["LineStrips3D:strips"][-1][0]) for _, e in segments]
        stitched = np.concatenate([pieces[0]] + [p[1:] for p in pieces[1:]])
        assert np.allclose(stitched, logged[m]["fl"], atol=ATOL_M)
    assert data["metrics/queue/1"].n_rows() == len(queue_t)
    assert "metrics/queue/0" not in data or data["metrics/queue/0"].n_rows() == 0
    assert data["metrics/dispatch/done_tasks"].n_rows() == len(queue_t)
    assert data["events"].rows["mission_time"]["TextLog:text"] == [["UAV 0: OFFBOARD"]]

    # user 0 -> UAV 1 from t=2 s to t=4 s: a row at each event and at each UAV 1 sample in between
    links = data["world/links/0"]
    lt = links.times["mission_time"]
    strips = links.rows["mission_time"]["LineStrips3D:strips"]
    assert lt[0] == pytest.approx(2.0) and lt[-1] == pytest.approx(4.0)
    assert links.n_rows() == 41  # the start event, 39 samples strictly inside, the end event
    assert strips[-1] == []
    fl1 = np.array(logged[1]["fl"])
    for t_row, strip in zip(lt[:-1], strips[:-1]):
        line = np.array(strip[0])
        assert np.allclose(line[0], [*small_plan.instance.user_pos_m[0], 0.0], atol=ATOL_M)
        assert np.allclose(line[1], fl1[int(round(t_row * rate_hz))], atol=ATOL_M)  # follows UAV 1's flown position
    assert data["world/links/2"].n_rows() == 2  # on, off one sample later
    colors = data["world/users/0"].rows["mission_time"]["Points3D:colors"]
    assert colors == [[rgba(USER_LOCAL_COLOR)], [rgba(uav_color(1))], [rgba(USER_LOCAL_COLOR)]]
    assert np.allclose(data["world/users/0"].times["mission_time"], [0.0, 2.0, 4.0])
    assert "world/links/1" not in data


def test_bulk_setpoint_track(small_plan, tmp_path):
    path = tmp_path / "track.rrd"
    t = np.linspace(0, 10, 201)
    pos = np.stack([t, 2 * t, np.full_like(t, 100.0)], axis=1)
    with make_recorder(f"save:{path}") as rec:
        rec.log_setpoint_track(0, t, pos)
        with pytest.raises(ValueError):
            rec.log_setpoint_track(0, t, pos[:, :2])
    data = read_rrd(path)
    assert data["world/uav/0/setpoint"].n_rows() == t.size
    assert np.allclose(np.array(data["world/uav/0/setpoint"].rows["mission_time"]["Points3D:positions"])[:, 0], pos,
                       atol=ATOL_M)


def test_live_misuse_is_reported(tmp_path, small_plan):
    with make_recorder(f"save:{tmp_path}/m.rrd") as rec:
        with pytest.raises(ValueError, match="log_plan"):
            rec.log_link(0, 1, 0.0)
        with pytest.raises(ValueError, match="reserved"):
            rec.log_metric("delay_s", 0.0, 1.0)
        with pytest.raises(ValueError, match="reserved"):
            rec.log_metric("queue/0", 0.0, 1.0)
        rec.log_plan(small_plan, planned_links=False)
        with pytest.raises(ValueError, match="user 99"):
            rec.log_link(99, 0, 0.0)
        rec.log_flown(0, 0.0, (1.0, 2.0))  # a pair, not a triple
        with pytest.raises(ValueError, match="triples"):
            rec.flush()


def test_a_bad_sample_never_stops_the_flight(tmp_path):
    """A flush from a live call drops a bad batch with a warning; close() reports it."""
    path = tmp_path / "bad.rrd"
    rec = make_recorder(f"save:{path}", clock=StepClock(), batch_rows=3)
    with pytest.warns(RuntimeWarning, match="dropped a batch.*finite"):
        rec.log_flown(0, 0.0, (1.0, 2.0, 3.0))
        rec.log_flown(0, float("nan"), (1.0, 2.0, 3.0))
        rec.log_flown(0, 0.1, (1.0, 2.0, 3.0))  # the third row triggers the flush, which fails
    for k in range(3):
        rec.log_flown(0, 1.0 + k, (1.0, 2.0, 3.0))  # logging goes on
    with pytest.raises(RecorderError, match="1 batch"):
        rec.close()
    assert read_rrd(path)["world/uav/0/flown"].n_rows() == 3


def test_row_batching_flushes_by_count(tmp_path):
    clock = StepClock()  # never advances: only the row count triggers flushes
    path = tmp_path / "batch.rrd"
    rec = make_recorder(f"save:{path}", clock=clock, batch_rows=10)
    for k in range(25):
        rec.log_tracking_error(0, k * 0.05, float(k))
    assert len(rec._uav_groups[0].tracking.t) == 5  # 2 flushes of 10 went out, 5 wait
    rec.close()
    rec.close()  # idempotent
    values = np.ravel(read_rrd(path)["metrics/tracking_error_m/0"].rows["mission_time"]["Scalars:scalars"])
    assert np.array_equal(values, np.arange(25.0))


# ------------------------------------------------------------------ CLI


def test_cli_view_saves_a_recording(small_plan, tmp_path, capsys):
    from planner.plan import write_plan

    plan_path, rrd = tmp_path / "p.json", tmp_path / "v.rrd"
    write_plan(small_plan, plan_path)
    assert main(["view", str(plan_path), "--rerun", f"save:{rrd}"]) == 0
    out = capsys.readouterr().out
    assert f"recording to {rrd}" in out and "2 UAVs, 4 users, 20 slots" in out
    assert read_rrd(rrd)["world/uav/0/plan"].static


@pytest.mark.parametrize("argv_tail, expected", [
    (["--rerun", "nope"], "--rerun: expected spawn, serve or save:PATH.rrd, got 'nope'"),
    (["--rerun", "save:/no/such/dir/v.rrd"], "does not exist"),
])
def test_cli_view_bad_sink_is_exit_2(argv_tail, expected, tmp_path, capsys, local_plan):
    from planner.plan import write_plan

    write_plan(local_plan, tmp_path / "p.json")
    assert main(["view", str(tmp_path / "p.json"), *argv_tail]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1


def test_cli_view_missing_plan_is_exit_2(tmp_path, capsys):
    assert main(["view", str(tmp_path / "none.json"), "--rerun", f"save:{tmp_path}/v.rrd"]) == 2
    assert capsys.readouterr().err.strip() == f"{tmp_path / 'none.json'}: no such file"


# ------------------------------------------------------------------ the benchmark helpers


def test_bench_helpers_run(tmp_path):
    from tools.bench_viz import compare_setpoint_rates, measure_call_overhead

    stats = measure_call_overhead("buffered", 2, seconds=2.0)
    assert stats.calls > 0 and stats.median_us < 1000
    seen = []

    def run_flight(rec):
        seen.append(rec.enabled)
        for k in range(40):
            rec.log_setpoint(0, k / 20, (0.0, 0.0, 100.0))
        return 20.0 if not rec.enabled else 19.5

    result = compare_setpoint_rates(run_flight, sink="save:", repeats=2)
    assert seen == [False, True, False, True]
    assert result.rate_without_hz == 20.0 and result.rate_with_hz == 19.5
    assert result.change == pytest.approx(-0.025) and result.ok and "ok" in result.line()


def test_a_recorder_starts_nothing_until_opened(tmp_path):
    """Building a Recorder touches no file and starts no process; open() (or `with`) connects the sink."""
    import psutil

    from mecflight.viz import Recorder, RecorderError

    path = tmp_path / "lazy.rrd"
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    rec = Recorder(parse_sink(f"save:{path}"))
    assert not rec.is_open and not path.exists()
    assert {p.pid for p in psutil.Process().children(recursive=True)} == before
    with pytest.raises(RecorderError, match="not open"):
        rec.flush()
    with rec:
        assert rec.is_open and path.exists()
    assert read_rrd(path)  # the opened recording was finished on leaving the block
    Recorder(parse_sink("serve")).close()  # never opened: nothing to stop
