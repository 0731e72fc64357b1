"""The live rerun sinks with real processes: serve on localhost, spawn failing cleanly, the CLI end to end."""

import os
import signal
import warnings
import socket
import subprocess
import sys
import urllib.request
from urllib.parse import unquote

import psutil
import pytest

from planner.errors import InputError
from planner.plan import write_plan

from mecflight import viz
from mecflight.planning import plan as plan_mission
from mecflight.viz import make_recorder
from tests.support.rrd import read_rrd
from tests.support.processes import stop_process

# serve takes rerun's default port when free and spawn looks for a viewer there: one xdist worker runs them all
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("rerun_default_port")]


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("viz") / "plan.json"
    write_plan(plan_mission(None, "local", 0), path)
    return path


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _headless_env():
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}


def test_serve_binds_localhost_and_streams_the_plan(plan_file, tmp_path):
    from planner.plan import read_plan

    plan = read_plan(plan_file)
    lines = []
    rec = make_recorder("serve", layout="plan", announce=lines.append)
    server = rec._server
    try:
        assert lines == [f"rerun: web viewer at {rec.url}"]
        assert rec.url.startswith("http://127.0.0.1:")
        grpc_uri = unquote(rec.url.split("?url=", 1)[1])
        assert grpc_uri.startswith("rerun+http://127.0.0.1:") and grpc_uri.endswith("/proxy")
        listening = [c.laddr for c in psutil.Process(server.pid).net_connections(kind="inet")
                     if c.status == psutil.CONN_LISTEN]
        assert len(listening) >= 2 and all(a.ip == "127.0.0.1" for a in listening), listening
        with urllib.request.urlopen(rec.url.split("?", 1)[0], timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()

        rec.log_plan(plan)
        rec.flush()
        # a second client pulls the served stream into a file: the data really went through the server
        pulled = tmp_path / "pulled.rrd"
        client = subprocess.Popen(
            [viz.sinks._viewer_binary("serve"), grpc_uri, "--save", str(pulled), "--bind", "127.0.0.1",
             "--port", str(_free_port())],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env={**os.environ, "RERUN_APP_ONLY": "true"})
        try:
            data = {}
            for _ in range(100):  # up to 20 s
                try:
                    client.wait(timeout=0.2)
                    break
                except subprocess.TimeoutExpired:
                    pass
                if pulled.exists() and pulled.stat().st_size > 0:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # the running client's file has no footer yet
                        try:
                            data = read_rrd(pulled)
                        except ValueError:  # only the header is on disk yet: no recording store to read
                            continue
                    if "world/uav/1/plan" in data and data.get("metrics/delay_s") and data["metrics/delay_s"].n_rows():
                        break
            assert "world/uav/1/plan" in data, sorted(data)
            assert data["world/users/0"].n_rows() == plan.scenario.time.n_slots
        finally:
            stop_process(client, signal.SIGINT)
    finally:
        rec.close()
    assert server.poll() is not None  # close() stops the server it started


def test_spawn_with_a_dead_display_reports_the_viewer_error(monkeypatch):
    if viz.sinks.listening(viz.DEFAULT_GRPC_PORT):
        pytest.skip("a rerun viewer is already listening on 9876; spawn would reuse it")
    monkeypatch.setenv("DISPLAY", ":987")  # set, but nothing serves it
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    with pytest.raises(InputError) as err:
        make_recorder("spawn")
    message = str(err.value)
    assert message.startswith("rerun: spawn: the rerun viewer exited") and "\n" not in message
    left = [p for p in psutil.Process().children(recursive=True) if p.pid not in before and p.is_running()
            and p.status() != psutil.STATUS_ZOMBIE]
    assert left == []


def test_cli_view_save_as_a_console_script(plan_file, tmp_path):
    rrd = tmp_path / "v.rrd"
    proc = subprocess.run([sys.executable, "-m", "mecflight", "view", str(plan_file), "--rerun", f"save:{rrd}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    data = read_rrd(rrd)
    assert data["world/uav/0/plan"].static and data["metrics/delay_s"].n_rows() == 50


def test_cli_view_default_spawn_without_display_is_one_line_exit_2(plan_file):
    if viz.sinks.listening(viz.DEFAULT_GRPC_PORT):
        pytest.skip("a rerun viewer is already listening on 9876")
    proc = subprocess.run([sys.executable, "-m", "mecflight", "view", str(plan_file)], capture_output=True,
                          text=True, timeout=120, env=_headless_env())
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("--rerun: spawn: no display for the native viewer (DISPLAY and WAYLAND_DISPLAY "
                                   "are unset); use --rerun serve or --rerun save:PATH.rrd")


def test_cli_view_serve_prints_the_url_and_stops_on_ctrl_c(plan_file):
    proc = subprocess.Popen([sys.executable, "-m", "mecflight", "view", str(plan_file), "--rerun", "serve"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        for _ in range(3):
            line = proc.stdout.readline()
            if line.startswith("rerun: web viewer at "):
                url = line.split(" at ", 1)[1].strip()
            if line.startswith("serving"):
                break
        assert url and url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url.split("?", 1)[0], timeout=10) as page:
            assert page.status == 200
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert "logged" in out and "-> serve" in out
    assert "Traceback" not in err
