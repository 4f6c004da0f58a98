"""The `ray` engine (extra: `pip install gfexp[ray]`): one Ray task per run, with its resources.

Connects to the cluster at `engine.address`, else `RAY_ADDRESS`, else `auto`; with no cluster
running it starts a local one. Each task runs `python -m gfexp.runner RUN_DIR` in a subprocess of
its worker (Ray sets `CUDA_VISIBLE_DEVICES` for the task's GPUs), so a run behaves the same on
every engine. The store must be on a filesystem every node sees; results never travel through
Ray, and locks are held by the sweep process (the driver).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from gfexp.engine.base import Engine, describe_exit, die_with_parent, git_commit, runner_command
from gfexp.errors import UserError
from gfexp.registry import ENGINE


def _run_task(command: list[str], cwd: str, env_extra: dict[str, str], log_path: str) -> str:
    """Body of one Ray task (runs on a worker): the runner in a fresh subprocess."""
    env = dict(os.environ)
    env.update(env_extra)
    env.setdefault("CUDA_VISIBLE_DEVICES", "")  # a task without GPUs sees none
    with open(log_path, "ab") as log:
        proc = subprocess.run(command, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=log,
                              stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
    return describe_exit(proc.returncode)


@ENGINE.register("ray")
class RayEngine(Engine):
    """One task per run, `num_cpus`/`num_gpus` from the sweep's `resources`."""

    name = "ray"

    def setup(self) -> None:
        try:
            import ray
        except ImportError as exc:
            raise UserError("the ray engine needs the `ray` extra: pip install 'gfexp[ray]'",
                            key="engine.name", value="ray") from exc
        self._ray = ray
        self._started_here = False
        if not ray.is_initialized():
            address = self.address or os.environ.get("RAY_ADDRESS") or "auto"
            try:
                ray.init(address=address, log_to_driver=False)
            except ConnectionError:
                if self.address:
                    raise UserError("cannot connect to the Ray cluster", key="engine.address",
                                    value=self.address) from None
                ray.init(log_to_driver=False)  # no cluster: a local one for this sweep
                self._started_here = True
        cpus = self.resources.cpus if self.resources is not None else 1.0
        gpus = self.resources.gpus if self.resources is not None else None
        if gpus is None:
            gpus = 1.0 if ray.cluster_resources().get("GPU", 0) > 0 else 0.0
        self._task = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(_run_task)
        # What travels from the driver to every task: the imports path (so `imports:` plugins
        # resolve on the workers too) and the GFEXP_* variables; nothing else of the driver's env.
        self._env = {k: v for k, v in os.environ.items() if k.startswith("GFEXP_")}
        self._env.update(GFEXP_GIT_COMMIT=git_commit() or "", PYTHONPATH=os.pathsep.join(
            filter(None, [os.getcwd(), os.environ.get("PYTHONPATH")])))

    def teardown(self) -> None:
        if getattr(self, "_started_here", False):
            self._ray.shutdown()

    def start(self, run_dir: Path, gpu_slots: list[int]):
        run_dir = Path(run_dir).resolve()
        return self._task.remote(runner_command(run_dir), os.getcwd(), self._env,
                                 str(run_dir / "log.txt"))

    def poll(self, handle) -> str | None:
        ready, _ = self._ray.wait([handle], timeout=0)
        if not ready:
            return None
        try:
            return self._ray.get(handle)
        except Exception as exc:  # the task itself failed (worker died, cancelled)
            return f"ray task failed: {type(exc).__name__}: {exc}"

    def stop(self, handle) -> None:
        try:
            self._ray.cancel(handle, force=True)
        except Exception:  # already finished or gone: nothing left to stop
            pass
