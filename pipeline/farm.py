"""Render a dataset as Ray tasks, one per shard, then merge the shards.

    python -m pipeline.farm --preset presets/default.toml --out out/big --num 50000 --shards 64
    python -m pipeline.farm ... --address ray://head:10001   # an existing Ray cluster

Each task runs ``pipeline/render.py --shard K/N --out OUT/shards/K`` in its own process
(Blender holds one scene per process), so a task is exactly the command a user or a
SLURM array job would run, and a failed or killed task resumes where it stopped when it
is retried. The driver polls the shard folders for finished images to print progress
and merges the shards into OUT when all are done. On a cluster, OUT and the repository
must be at the same path on every node (a shared filesystem).

Ray is an optional extra: ``pip install -r requirements-farm.txt``.
Exit codes: 0 done, 1 a shard failed after its retries or the merge found gaps,
2 bad input or Ray missing.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

from .cli import resolve_config
from .core.base.runner import ArgumentParser, BadInput, Failed, run
from .core.config.config import ConfigError
from .core.folder.dataset import prepare_output
from .core.folder.layout import SPLITS, record_ids
from .core.folder.lock import hold_folder
from .core.scene.plan import plan_images, shard_jobs
from .merge import merge_shards

__all__ = ["build_parser", "shard_command", "main"]

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m pipeline.farm", description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", required=True, help="TOML preset (see presets/default.toml)")
    p.add_argument("--out", required=True, help="merged dataset folder; shards go to OUT/shards/K")
    p.add_argument("--shards", type=int, required=True, help="number of shards (Ray tasks)")
    p.add_argument("--num", type=int, help="total images, split as the preset's train/val ratio")
    p.add_argument("--seed", type=int, help="master seed (overrides [output] seed)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one preset value, as for render.py")
    p.add_argument("--amodal-method", choices=("single_pass", "per_object"))
    p.add_argument("--verbose", action="store_true",
                   help="every shard prints Blender's own render and warning lines too (render.py --verbose)")
    p.add_argument("--address", help="existing Ray cluster (e.g. ray://head:10001 or auto); default: a local one")
    p.add_argument("--num-cpus", type=int, help="CPUs of the local Ray instance (default: all)")
    p.add_argument("--cpus-per-shard", type=float, default=1.0, help="Ray CPUs each task reserves (default 1)")
    p.add_argument("--gpus-per-shard", type=float, default=0.0, help="Ray GPUs each task reserves (default 0)")
    p.add_argument("--retries", type=int, default=2, help="reruns of a failed shard before giving up (default 2)")
    p.add_argument("--shard-timeout", type=float, default=0.0, metavar="SECONDS",
                   help="end a shard's renderer that runs longer than this and count it as failed (it resumes "
                        "when retried); default 0: no limit")
    p.add_argument("--poll", type=float, default=2.0, help="seconds between progress checks (default 2)")
    return p


def shard_command(args, k: int, python: str = sys.executable) -> list[str]:
    """The render.py command of shard ``k`` (1-based): what one task, or one SLURM array job, runs."""
    cmd = [python, os.path.join(_ROOT, "pipeline", "render.py"), "--preset", os.path.abspath(args.preset),
           "--out", os.path.join(os.path.abspath(args.out), "shards", str(k)), "--shard", f"{k}/{args.shards}"]
    for flag, value in (("--num", args.num), ("--seed", args.seed), ("--amodal-method", args.amodal_method)):
        if value is not None:
            cmd += [flag, str(value)]
    for item in args.set:
        cmd += ["--set", item]
    if getattr(args, "verbose", False):
        cmd.append("--verbose")
    return cmd


def _die_with_parent() -> None:
    """In the renderer's process before exec: get SIGKILL when the task's process dies (Linux).

    A force-cancelled or killed Ray worker cannot end its child itself; without this the
    renderer would keep rendering (and writing into its shard) after the farm gave up on it.
    """
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _end(proc: subprocess.Popen) -> None:
    """Kill the renderer's process group (it runs in a session of its own) and reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


def _run_shard(cmd: list[str], log_path: str, cwd: str, timeout: float = 0.0) -> tuple[int, str, str]:
    """Body of the Ray task: run one shard's renderer, its output in ``log_path``.

    Returns (exit code, last lines of the log, node). It runs in the driver's working
    folder, so relative paths in ``--set`` overrides (a mesh_dir, say) mean in every shard
    what they meant on the driver's command line. A renderer past ``timeout`` seconds
    (0: none), or whose task is cancelled, is killed with its process group.
    """
    try:
        import ray

        node = ray.get_runtime_context().get_node_id()[:8] if ray.is_initialized() else "local"
    except ImportError:
        node = "local"
    os.makedirs(os.path.dirname(log_path), exist_ok=True)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=cwd, start_new_session=True,
                                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        try:
            rc = proc.wait(timeout=timeout or None)
        except subprocess.TimeoutExpired:
            _end(proc)
            msg = f"farm: shard timed out after {timeout:g} s (--shard-timeout); its renderer was killed\n"
            log.write(msg.encode())
            rc = 124
        except BaseException:  # cancelled (KeyboardInterrupt, TaskCancelledError): the renderer goes too
            _end(proc)
            raise
    with open(log_path, "rb") as fh:
        fh.seek(max(0, os.path.getsize(log_path) - 4000))
        tail = fh.read().decode(errors="replace")
    return rc, tail, node


def main(argv=None) -> int:
    """The farm's command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_farm, argv, what="the farm",
               interrupted="finished images are kept; rerun the same command to resume")


def _farm(argv) -> int:
    args = build_parser().parse_args(argv)
    if args.shards < 1:
        raise ConfigError(f"--shards: expected at least 1, got {args.shards}")
    if args.retries < 0:
        raise ConfigError(f"--retries: expected 0 or more, got {args.retries}")
    if not args.shard_timeout >= 0:
        raise ConfigError(f"--shard-timeout: expected 0 (no limit) or more seconds, got {args.shard_timeout:g}")
    cfg = resolve_config(args)
    try:
        import ray
    except ImportError:
        raise BadInput("pipeline.farm needs Ray, an optional extra: pip install -r requirements-farm.txt "
                       "(or run render.py --shard K/N yourself and merge with python -m pipeline.merge)") from None
    with hold_folder(args.out):  # refuses a folder another run holds, or of another dataset, before any work
        prepare_output(cfg, args.out)
    jobs = plan_images(cfg)
    n = args.shards
    expected = {k: len(shard_jobs(jobs, k, n)) for k in range(1, n + 1)}
    out = os.path.abspath(args.out)
    shard_dir = {k: os.path.join(out, "shards", str(k)) for k in expected}
    log_path = {k: os.path.join(out, "shards", f"{k}.log") for k in expected}

    if args.address:
        try:
            ray.init(address=args.address, log_to_driver=False)
        except ray.exceptions.AuthenticationError:
            raise BadInput(f"the Ray cluster at {args.address} uses token authentication and this machine has "
                           f"no token: copy the head's token (`ray get-auth-token` there) to ~/.ray/auth_token or "
                           f"to a file RAY_AUTH_TOKEN_PATH names") from None
        except ConnectionError as exc:
            raise BadInput(f"no Ray cluster at --address {args.address}: {exc}") from None
    else:
        ray.init(num_cpus=args.num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=args.cpus_per_shard, num_gpus=args.gpus_per_shard, max_retries=0)(_run_shard)
    print(f"farm: {len(jobs)} images in {n} shards on Ray {ray.__version__} "
          f"({'cluster ' + args.address if args.address else 'local instance'}, "
          f"{ray.cluster_resources().get('CPU', 0):g} CPUs) -> {out}", flush=True)

    def submit(k):
        return task.remote(shard_command(args, k), log_path[k], os.getcwd(), args.shard_timeout)

    running = {submit(k): k for k in expected if expected[k]}
    attempts = {k: 1 for k in running.values()}
    failed = {}
    shown = {k: -1 for k in expected}
    t0 = time.perf_counter()
    try:
        while running:
            ready, _ = ray.wait(list(running), num_returns=1, timeout=args.poll)
            for k in expected:
                done = sum(len(record_ids(shard_dir[k], s)) for s in SPLITS)
                if done != shown[k]:
                    shown[k] = done
                    print(f"shard {k}/{n}: {done}/{expected[k]} images ({time.perf_counter() - t0:.0f} s)",
                          flush=True)
            for ref in ready:
                k = running.pop(ref)
                try:
                    rc, tail, node = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died (node lost, out of memory)
                    rc, tail, node = -1, f"{type(exc).__name__}: {exc}", "?"
                if rc == 0:
                    print(f"shard {k}/{n}: done (node {node})", flush=True)
                    continue
                last = tail.strip().splitlines()[-1] if tail.strip() else ""
                if attempts[k] <= args.retries:
                    attempts[k] += 1
                    print(f"shard {k}/{n}: failed (exit {rc}: {last}) on node {node}; "
                          f"retry {attempts[k] - 1} of {args.retries}", flush=True)
                    running[submit(k)] = k
                else:
                    failed[k] = (rc, last)
    finally:
        # Interrupted (Ctrl-C) or failed: end the shards still running, renderers included
        # (a force-cancelled task's renderer gets SIGKILL with it; see _die_with_parent).
        for ref in running:
            ray.cancel(ref, force=True)
        if running:
            ray.wait(list(running), num_returns=len(running), timeout=30)
        ray.shutdown()
    if failed:
        raise Failed("; ".join(f"shard {k}/{n} failed {attempts[k]} times (exit {rc}: {last}); log: {log_path[k]}"
                               for k, (rc, last) in sorted(failed.items()))
                     + "; not merged; rerun the same command to retry the failed shards (finished images are kept)")

    merge_shards(out, [shard_dir[k] for k in expected if expected[k]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
