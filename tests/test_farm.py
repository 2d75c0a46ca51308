"""Sharded runs: pipeline.farm on a local Ray instance and pipeline.merge equal one unsharded run."""

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest

from support import ROOT, TINY, dataset_files, process_alive, render_cli

pytestmark = [pytest.mark.blender]


def python_module(*args, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def farmed(tmp_path_factory):
    pytest.importorskip("ray", reason="ray is not installed; `pip install -r requirements-farm.txt`")
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path_factory.mktemp("farm") / "farmed"
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(out), "--shards", "2",
                         "--num-cpus", "2", *TINY)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout


@pytest.mark.slow
def test_two_ray_shards_merge_to_the_unsharded_dataset(tiny_dataset, farmed):
    out, log = farmed
    assert "shard 1/2: 3/3 images" in log and "shard 2/2: 2/2 images" in log
    assert "shard 1/2: done" in log and "shard 2/2: done" in log
    # Each shard really rendered only its own images (ids 1, 3, 5 and 2, 4).
    for k, ids in ((1, {1, 3, 5}), (2, {2, 4})):
        records = {int(f[:6]) for _, _, fs in os.walk(out / "shards" / str(k) / "records") for f in fs}
        assert records == ids
    merged, whole = dataset_files(out), dataset_files(tiny_dataset)
    assert sorted(merged) == sorted(whole)
    assert [rel for rel in whole if merged[rel] != whole[rel]] == []


@pytest.mark.slow
def test_merge_is_idempotent_and_refuses_conflicting_ids(farmed, tmp_path):
    out, _ = farmed
    shards = [str(out / "shards" / k) for k in ("1", "2")]
    again = python_module("pipeline.merge", str(out), *shards)
    assert again.returncode == 0, again.stderr
    assert "0 new images" in again.stdout

    # A shard from another run holding image 3 with other content must not be mixed in.
    other = tmp_path / "other"
    shutil.copytree(out / "shards" / "1", other)
    rec = other / "records" / "train" / "000003.json"
    data = json.loads(rec.read_text())
    data["annotations"][0]["area"] += 1
    rec.write_text(json.dumps(data))
    clash = python_module("pipeline.merge", str(tmp_path / "merged"), shards[1], str(other), shards[0])
    assert clash.returncode == 2
    assert "image id 3 is in more than one shard with different content" in clash.stderr
    assert not (tmp_path / "merged" / "records").exists()


@pytest.mark.slow
def test_merge_refuses_shards_of_different_settings_and_reports_gaps(farmed, tiny_dataset, tmp_path):
    out, _ = farmed
    other = tmp_path / "seed1"
    shutil.copytree(out / "shards" / "2", other)
    cfg = other / "config.toml"
    cfg.write_text(cfg.read_text().replace("seed = 0", "seed = 1"))
    mixed = python_module("pipeline.merge", str(tmp_path / "m1"), str(out / "shards" / "1"), str(other))
    assert mixed.returncode == 2
    assert "made with other settings" in mixed.stderr and "output.seed = 0 vs 1" in mixed.stderr
    assert not (tmp_path / "m1").exists()

    partial = python_module("pipeline.merge", str(tmp_path / "m2"), str(out / "shards" / "1"))
    assert partial.returncode == 1
    assert "2 of 5 planned images are missing (000002, 000004)" in partial.stderr
    ok = python_module("pipeline.merge", str(tmp_path / "m2"), str(out / "shards" / "2"))
    assert ok.returncode == 0, ok.stderr
    assert dataset_files(tmp_path / "m2") == dataset_files(tiny_dataset)


@pytest.mark.slow
def test_farm_retries_a_failing_shard_then_exits_1_without_merging(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed; `pip install -r requirements-farm.txt`")
    out = tmp_path / "failing"
    # Shard 2's folder holds another seed's dataset, so its renderer exits 2 every time.
    (out / "shards" / "2").mkdir(parents=True)
    (out / "shards" / "2" / "config.toml").write_text('[output]\nseed = 7\n')
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(out), "--shards", "2",
                         "--retries", "1", "--num-cpus", "2", *TINY)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "shard 2/2: failed (exit 2" in proc.stdout and "retry 1 of 1" in proc.stdout
    assert "error: shard 2/2 failed 2 times" in proc.stderr and "2.log" in proc.stderr
    assert "shard 1/2: done" in proc.stdout
    assert not (out / "records").exists() and not (out / "annotations").exists()


def test_farm_rejects_bad_input_before_starting_ray(tmp_path):
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(tmp_path / "x"),
                         "--shards", "0")
    assert proc.returncode == 2 and "--shards: expected at least 1, got 0" in proc.stderr
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(tmp_path / "x"),
                         "--shards", "2", "--set", "camera.width_px=-5")
    assert proc.returncode == 2 and "camera" in proc.stderr and "width_px" in proc.stderr
    assert not (tmp_path / "x").exists()


def _wait_for(predicate, timeout: float, what: str, poll: float = 0.1):
    """Poll until ``predicate()`` is truthy; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    pytest.fail(f"timed out after {timeout:g} s waiting for {what}")


# A renderer that starts a child and runs until killed: neither ends on its own, so only the
# kill under test can end them, however slow the machine.
_SLEEPER = ("import os, signal, subprocess, sys\n"
            "child = subprocess.Popen(['sleep', 'infinity'])\n"
            "open(sys.argv[1], 'w').write(f'{os.getpid()} {child.pid}')\n"
            "signal.pause()\n")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_shard_past_its_timeout_is_killed_with_its_children(tmp_path):
    from pipeline.farm import _run_shard

    pids = tmp_path / "pids"
    t = time.monotonic()
    rc, tail, node = _run_shard([sys.executable, "-c", _SLEEPER, str(pids)], str(tmp_path / "s" / "1.log"),
                                str(tmp_path), timeout=3)
    assert time.monotonic() - t < 60
    assert rc == 124 and "timed out after 3 s" in tail and node == "local"
    for pid in map(int, pids.read_text().split()):  # the renderer and what it started
        _wait_for(lambda: not process_alive(pid), 30, f"process {pid} to end")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG and /proc are Linux's")
def test_a_killed_task_process_takes_its_renderer_with_it(tmp_path):
    """What a force-cancelled Ray task does to the shard: its process dies without cleaning up."""
    pids = tmp_path / "pids"
    task = subprocess.Popen([sys.executable, "-c",
                             "import sys; from pipeline.farm import _run_shard; "
                             "_run_shard([sys.executable, '-c', sys.argv[1], sys.argv[2]], sys.argv[3], '.')",
                             _SLEEPER, str(pids), str(tmp_path / "1.log")], cwd=ROOT)
    try:
        _wait_for(lambda: pids.exists() and len(pids.read_text().split()) == 2, 60, "the renderer to start")
        renderer = int(pids.read_text().split()[0])
        os.kill(task.pid, signal.SIGKILL)
        task.wait(30)
        _wait_for(lambda: not process_alive(renderer), 30, "the orphaned renderer to end")
    finally:
        task.kill()
        task.wait()
        if pids.exists():
            for pid in map(int, pids.read_text().split()):
                if process_alive(pid):
                    os.kill(pid, signal.SIGKILL)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _descendants(pid: int) -> list:
    children = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


class RayCluster:
    """A real two-node Ray cluster on this machine: ``ray start --head`` and one ``ray start
    --address`` worker node, each with 1 CPU, its own temp folder and explicit loopback ports,
    token authentication with a token of its own. ``close`` ends exactly what it started."""

    def __init__(self):
        import ray  # noqa: F401  (the ray command comes with it)

        self.ray = os.path.join(os.path.dirname(sys.executable), "ray")
        self.root = tempfile.mkdtemp(prefix="amodal-ray-", dir="/tmp")  # unix socket paths must stay short
        self.token = os.path.join(self.root, "token")
        with open(os.open(self.token, os.O_WRONLY | os.O_CREAT, 0o600), "w") as fh:
            fh.write(secrets.token_hex(32))
        self.env = {**os.environ, "RAY_AUTH_TOKEN_PATH": self.token, "RAY_USAGE_STATS_ENABLED": "0"}
        self.env.pop("RAY_ADDRESS", None)
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.procs = []

    def _node(self, name: str, *args) -> None:
        temp = os.path.join(self.root, name)
        os.makedirs(temp)
        ports = ["--node-manager-port", "--object-manager-port", "--dashboard-agent-listen-port",
                 "--dashboard-agent-grpc-port", "--runtime-env-agent-port", "--metrics-export-port"]
        cmd = [self.ray, "start", *args, "--node-ip-address", "127.0.0.1", "--num-cpus", "1", "--temp-dir", temp,
               "--object-store-memory", str(100 * 2 ** 20), "--disable-usage-stats", "--block",
               *[a for flag in ports for a in (flag, str(_free_port()))]]
        log = open(os.path.join(self.root, f"{name}.log"), "wb")
        self.procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                           start_new_session=True))
        log.close()

    def log(self) -> str:
        text = ""
        for name in ("head", "worker"):
            path = os.path.join(self.root, f"{name}.log")
            if os.path.exists(path):
                with open(path, errors="replace") as fh:
                    text += f"--- {name}\n" + fh.read()[-1500:]
        return text

    def _nodes_alive(self) -> int:
        proc = subprocess.run([sys.executable, "-c", "import ray; ray.init(address=__import__('sys').argv[1], "
                               "log_to_driver=False); print(sum(n['Alive'] for n in ray.nodes()))", self.address],
                              capture_output=True, text=True, env=self.env, timeout=120)
        return int(proc.stdout.split()[-1]) if proc.returncode == 0 and proc.stdout.split() else 0

    def start(self) -> "RayCluster":
        self._node("head", "--head", "--port", str(self.port), "--include-dashboard", "false",
                   "--ray-client-server-port", str(_free_port()))
        _wait_for(lambda: os.path.exists(os.path.join(self.root, "head.log"))
                  and "Ray runtime started" in open(os.path.join(self.root, "head.log"), errors="replace").read()
                  or self.procs[0].poll() is not None, 180, "the Ray head node to start", poll=0.5)
        assert self.procs[0].poll() is None, self.log()
        self._node("worker", "--address", self.address)
        deadline = time.monotonic() + 180
        while self._nodes_alive() < 2:
            assert all(p.poll() is None for p in self.procs), self.log()
            assert time.monotonic() < deadline, "the Ray worker node never joined\n" + self.log()
            time.sleep(1)
        return self

    def close(self) -> None:
        for proc in reversed(self.procs):  # worker first, then the head
            started = _descendants(proc.pid)
            proc.terminate()  # `ray start --block` drains and stops its node on SIGTERM
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            for pid in started:  # anything the node left behind
                if process_alive(pid):
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
        shutil.rmtree(self.root, ignore_errors=True)


@pytest.fixture
def ray_cluster():
    pytest.importorskip("ray", reason="ray is not installed; `pip install -r requirements-farm.txt`")
    if not sys.platform.startswith("linux"):
        pytest.skip("the cluster test reads /proc")
    cluster = RayCluster()
    try:
        yield cluster.start()
    finally:
        cluster.close()


def _renderer_of(out, k):
    """Pid of the render.py process writing shard ``k`` of ``out``, or None."""
    want = os.path.join(str(out), "shards", str(k)).encode()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/cmdline", "rb") as fh:
                    argv = fh.read().split(b"\0")
            except OSError:
                continue
            if any(a.endswith(b"render.py") for a in argv) and want in argv:
                return int(d)
    return None


@pytest.mark.slow
def test_farm_on_a_two_node_ray_cluster_survives_a_killed_shard(ray_cluster, tiny_dataset, tmp_path):
    out = tmp_path / "cluster"
    farm = subprocess.Popen([sys.executable, "-m", "pipeline.farm", "--preset", "presets/quick.toml", "--out",
                             str(out), "--shards", "2", "--address", ray_cluster.address, "--poll", "0.5",
                             "--retries", "2", *TINY], cwd=ROOT, env=ray_cluster.env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # Shard 1 renders images 1, 3 and 5: kill its renderer once the first is written.
        first = out / "shards" / "1" / "records" / "train" / "000001.json"
        _wait_for(lambda: first.exists() or farm.poll() is not None, 600, "shard 1's first image", poll=0.05)
        pid = _renderer_of(out, 1)
        assert pid is not None and farm.poll() is None, "shard 1 finished before it could be killed"
        os.kill(pid, signal.SIGKILL)
        stdout, _ = farm.communicate(timeout=900)
    finally:
        if farm.poll() is None:
            farm.kill()
            farm.communicate()
    assert farm.returncode == 0, stdout[-4000:] + ray_cluster.log()
    assert "2 CPUs" in stdout and f"cluster {ray_cluster.address}" in stdout
    assert "shard 1/2: failed (exit -9" in stdout and "retry 1 of 2" in stdout, stdout
    assert "shard 2/2: retry" not in stdout
    with open(out / "shards" / "1.log") as fh:
        assert "resuming: 1 of 3 images already done" in fh.read()
    # Both nodes rendered: the two shards report different node ids when they finish.
    # Both nodes rendered: shard 1's first try and shard 2 ran at once, one on each 1-CPU node.
    failed_on = re.search(r"shard 1/2: failed .* on node (\w+);", stdout).group(1)
    done_on = re.search(r"shard 2/2: done \(node (\w+)\)", stdout).group(1)
    assert failed_on != done_on, stdout
    merged, whole = dataset_files(out), dataset_files(tiny_dataset)
    assert sorted(merged) == sorted(whole)
    assert [rel for rel in whole if merged[rel] != whole[rel]] == []


def test_each_shard_command_carries_the_farm_s_flags_verbose_included():
    from pipeline.farm import build_parser, shard_command

    args = build_parser().parse_args(["--preset", "presets/quick.toml", "--out", "o", "--shards", "3", "--num", "9",
                                      "--set", "camera.width_px=64", "--verbose"])
    cmd = shard_command(args, 2, python="py")
    assert cmd[:2] == ["py", os.path.join(ROOT, "pipeline", "render.py")]
    assert cmd[cmd.index("--shard") + 1] == "2/3" and cmd[cmd.index("--num") + 1] == "9"
    assert cmd[cmd.index("--set") + 1] == "camera.width_px=64" and cmd[-1] == "--verbose"
    quiet = shard_command(build_parser().parse_args(["--preset", "p.toml", "--out", "o", "--shards", "1"]), 1)
    assert "--verbose" not in quiet
