"""A real Ray cluster for tests: ``run_in_cluster(script)`` runs a Python driver on a fresh multi-node cluster.

The cluster lives in a namespace of its own (``unshare --net --pid --fork --mount-proc``) whose only network is
loopback, so Ray can neither listen on nor probe any other address (issue 12's network rule): the head node
(``ray start --head --node-ip-address=127.0.0.1 --port=P --num-cpus=C``) and ``nodes - 1`` worker nodes
(``ray start --address=127.0.0.1:P --num-cpus=C``) start, then the driver ``script`` runs with ``RAY_ADDRESS`` set
to ``127.0.0.1:P`` (it connects with ``ray.init(address=os.environ["RAY_ADDRESS"])``). The namespace's first
process is its shell; when the shell exits (or is killed on the timeout, ``unshare --kill-child``) the kernel
ends every process of the namespace, so nothing of the cluster outlives the call and no process outside it is
touched. Each call has its own ``--temp-dir`` (other clusters on the machine keep theirs).
"""

from __future__ import annotations

import os
import secrets
import shlex
import shutil
import subprocess
import sys
import tempfile

__all__ = ["run_in_cluster", "can_run_cluster"]

PORT = 6379


def can_run_cluster() -> bool:
    """True if this machine can make the namespace (root with ``unshare``/``ip``) and has the ``ray`` command."""
    ray = os.path.join(os.path.dirname(sys.executable), "ray")
    return os.geteuid() == 0 and bool(shutil.which("unshare")) and bool(shutil.which("ip")) and os.path.exists(ray)


def run_in_cluster(script: str, *, nodes: int = 2, cpus_per_node: int = 1, timeout: float = 180,
                   env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the Python source ``script`` as the driver of a ``nodes``-node Ray cluster (``cpus_per_node`` CPUs each)
    on 127.0.0.1 inside a fresh loopback-only namespace; return the driver's completed process (``returncode``,
    ``stdout``, ``stderr`` as text; the cluster's start-up output is in ``stderr`` too). ``env``: extra
    environment variables of the nodes and the driver. Raises ``subprocess.TimeoutExpired`` after ``timeout`` s
    (the namespace is ended first)."""
    if nodes < 1 or cpus_per_node < 1:
        raise ValueError(f"nodes and cpus_per_node must be >= 1, got nodes={nodes}, cpus_per_node={cpus_per_node}")
    ray = os.path.join(os.path.dirname(sys.executable), "ray")
    tmp = tempfile.mkdtemp(prefix="rns")  # short: Ray's unix sockets live under it (107-character limit)
    try:
        path = os.path.join(tmp, "driver.py")
        with open(path, "w") as f:
            f.write(script)
        q = shlex.quote
        common = f"--node-ip-address=127.0.0.1 --num-cpus={int(cpus_per_node)} --disable-usage-stats"
        lines = ["set -e", "ip link set lo up",
                 f"{q(ray)} start --head --port={PORT} {common} --include-dashboard=false "
                 f"--temp-dir={q(os.path.join(tmp, 'ray'))} >&2"]
        lines += [f"{q(ray)} start --address=127.0.0.1:{PORT} {common} >&2"] * (nodes - 1)
        lines += ["set +e", f"RAY_ADDRESS=127.0.0.1:{PORT} {q(sys.executable)} {q(path)}", "exit $?"]
        # Ray 2.60's token authentication with a fresh token of this cluster's own (never ~/.ray/auth_token,
        # which other clusters on the machine share)
        full_env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "token",
                    "RAY_AUTH_TOKEN": secrets.token_hex(32), **(env or {})}
        full_env.pop("RAY_AUTH_TOKEN_PATH", None)
        return subprocess.run(["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child",
                               "bash", "-c", "\n".join(lines)],
                              capture_output=True, text=True, timeout=timeout, env=full_env, cwd=tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
