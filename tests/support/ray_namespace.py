"""A real Ray cluster for the tests, inside a network namespace of its own with only loopback (issue 12).

:func:`run_all_in_cluster` runs, in a fresh ``unshare --net --pid --fork --mount-proc --kill-child`` namespace with
``ip link set lo up`` (so that Ray can neither listen on nor probe any address but 127.0.0.1):

0. ``ray get-auth-token --generate``: Ray's token authentication (the default from Ray 2.61 on; asked for with
   ``RAY_AUTH_MODE=token`` on every node and driver, so that Ray 2.60 runs the same way): the token is written to
   ``$HOME/.ray/auth_token``, the one ``HOME`` that the nodes and drivers share,
1. ``ray start --head --node-ip-address=127.0.0.1 --port=PORT --num-cpus=C --include-dashboard=false``,
2. ``ray start --address=127.0.0.1:PORT --num-cpus=C`` for each further node,
3. the Python drivers, one after the other (each connects with ``ray.init(address=ADDRESS)``; ``RAY_ADDRESS`` is
   set too),
4. ``ray stop``; then the namespace ends (its pid 1 exits, the kernel ends whatever is left in it).

Every node has its own ``HOME`` and ``--temp-dir`` under one temporary folder (removed afterwards), so that
nothing is shared with other Ray users of the machine (``~/.ray``, ``/tmp/ray``). The test process itself never
starts Ray. :data:`SKIP_REASON` is None where namespaces can be made (root, ``unshare``, ``ip`` present), else
why not; mark tests with ``pytest.mark.skipif(SKIP_REASON is not None, reason=SKIP_REASON or "")``.
"""

from __future__ import annotations

import os
import pathlib
import shlex
import shutil
import subprocess
import sys
import tempfile

__all__ = ["PORT", "ADDRESS", "OBJECT_STORE_BYTES", "SKIP_REASON", "namespace_skip_reason",
           "run_all_in_cluster", "register_driver", "run_registered"]

PORT = 6379  # the namespace is fresh: nothing else listens in it
ADDRESS = f"127.0.0.1:{PORT}"
OBJECT_STORE_BYTES = 300_000_000  # per node: small, the machine is shared
ROOT = pathlib.Path(__file__).resolve().parents[1]
_RAY = str(pathlib.Path(sys.executable).with_name("ray"))
_UNSHARE = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child"]


def namespace_skip_reason() -> str | None:
    """None if a loopback-only namespace can be made here and Ray is installed, else the reason why not."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return "ray is not installed (the distributed extra: pip install -e '.[distributed]')"
    if not os.path.exists(_RAY):
        return f"the ray command is not next to the Python executable ({_RAY})"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool!r} is not on PATH (util-linux / iproute2)"
    try:
        r = subprocess.run([*_UNSHARE, "bash", "-c", "ip link set lo up"], capture_output=True, text=True,
                           timeout=30)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"unshare failed: {err}"
    if r.returncode != 0:
        return f"unshare --net --pid is not permitted here (needs root or CAP_SYS_ADMIN): {r.stderr.strip()}"
    return None


SKIP_REASON = namespace_skip_reason()


def run_all_in_cluster(drivers, *, nodes: int = 2, cpus_per_node: int = 1,
                       timeout: float = 180) -> list[subprocess.CompletedProcess]:
    """Run the Python drivers ``[(script, env), ...]`` one after the other on ONE fresh ``nodes``-node Ray cluster
    (``cpus_per_node`` CPUs each; starting Ray costs ~15 s) inside its own loopback-only namespace; returns each
    driver's completed process (``stdout``, ``stderr`` as text; ``returncode`` is the driver's, or 97 if a node did
    not start: its log is in ``stderr``).

    ``env``: a driver's extra environment variables. The nodes, hence the workers, get every driver's (their
    ``PYTHONPATH`` entries joined), each driver its own; the repository root is put first on ``PYTHONPATH`` so that
    the workers import this checkout. On ``timeout`` (s) the namespace is ended and
    :class:`subprocess.TimeoutExpired` raised."""
    if int(nodes) < 1 or int(cpus_per_node) < 1:
        raise ValueError(f"nodes and cpus_per_node must be >= 1, got nodes={nodes!r}, cpus_per_node={cpus_per_node!r}")
    tmp = tempfile.mkdtemp(prefix="rayns.", dir="/tmp")  # short: Ray's unix sockets live under it
    try:
        def path_of(extra):
            return [str(ROOT), *filter(None, [extra.get("PYTHONPATH"), os.environ.get("PYTHONPATH")])]

        full_env = dict(os.environ)
        paths = [str(ROOT)]
        for _, extra in drivers:
            full_env.update({k: v for k, v in extra.items() if k != "PYTHONPATH"})
            paths += [p for p in path_of(extra) if p not in paths]
        full_env["PYTHONPATH"] = os.pathsep.join(paths)
        full_env.update(HOME=tmp, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="token")
        for var in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):  # the token is the one made below, in HOME
            full_env.pop(var, None)
        full_env.pop("RAY_ADDRESS", None)
        q = shlex.quote
        common = (f"--node-ip-address=127.0.0.1 --num-cpus={int(cpus_per_node)} "
                  f"--object-store-memory={OBJECT_STORE_BYTES}")
        lines = [
            "ip link set lo up",
            f"{q(_RAY)} get-auth-token --generate > /dev/null 2> {q(tmp)}/token.log "
            f"|| {{ cat {q(tmp)}/token.log >&2; exit 97; }}",
            f"{q(_RAY)} start --head --port={PORT} {common} --include-dashboard=false --temp-dir={q(tmp)}/ray "
            f"--disable-usage-stats > {q(tmp)}/node0.log 2>&1 || {{ cat {q(tmp)}/node0.log >&2; exit 97; }}",
        ]
        for i in range(1, int(nodes)):
            lines.append(f"{q(_RAY)} start --address={ADDRESS} {common} --disable-usage-stats > {q(tmp)}/node{i}.log "
                         f"2>&1 || {{ cat {q(tmp)}/node{i}.log >&2; {q(_RAY)} stop > /dev/null 2>&1; exit 97; }}")
        for i, (script, extra) in enumerate(drivers):
            driver = os.path.join(tmp, f"driver{i}.py")
            with open(driver, "w") as f:
                f.write(script)
            assign = " ".join(f"{k}={q(v)}" for k, v in {**extra, "PYTHONPATH": os.pathsep.join(path_of(extra)),
                                                          "RAY_ADDRESS": ADDRESS}.items())
            lines.append(f"env {assign} {q(sys.executable)} {q(driver)} > {q(tmp)}/out{i} 2> {q(tmp)}/err{i}; "
                         f"echo $? > {q(tmp)}/rc{i}")
        lines += [f"{q(_RAY)} stop > /dev/null 2>&1", "exit 0"]
        cluster = subprocess.run([*_UNSHARE, "bash", "-c", "\n".join(lines)], capture_output=True, text=True,
                                 timeout=timeout, env=full_env, cwd=str(ROOT))
        out = []
        for i, (script, _) in enumerate(drivers):
            rc_file = os.path.join(tmp, f"rc{i}")
            if not os.path.exists(rc_file):  # a node did not start (97): no driver ran
                out.append(subprocess.CompletedProcess(script, cluster.returncode, cluster.stdout, cluster.stderr))
                continue
            with open(rc_file) as f, open(os.path.join(tmp, f"out{i}")) as fo, open(os.path.join(tmp, f"err{i}")) as fe:
                out.append(subprocess.CompletedProcess(script, int(f.read()), fo.read(), fe.read()))
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: the drivers of the suite's one shared cluster, by name: ``(script, env_for, timeout)`` (:func:`register_driver`)
_DRIVERS: dict = {}


def register_driver(name: str, script: str, env_for, timeout: float) -> None:
    """Declare a driver of the suite's shared cluster (a test module does so when it is imported, i.e. collected):
    ``env_for(folder) -> env`` gives its environment variables for its own empty ``folder``; ``timeout`` (s) is its
    share of the cluster's. The fixture ``ray_cluster`` (tests/conftest.py) runs every declared driver once, in one
    cluster, at its first use."""
    _DRIVERS[name] = (script, env_for, float(timeout))


def run_registered(root) -> dict:
    """Run the declared drivers one after the other on one two-node cluster (1 CPU each); ``{name: (completed
    process, its folder under root)}``."""
    import pathlib

    folders = {name: pathlib.Path(root) / name for name in _DRIVERS}
    for f in folders.values():
        f.mkdir(parents=True, exist_ok=True)
    names = list(_DRIVERS)
    drivers = [(_DRIVERS[n][0], _DRIVERS[n][1](folders[n])) for n in names]
    procs = run_all_in_cluster(drivers, nodes=2, cpus_per_node=1, timeout=sum(_DRIVERS[n][2] for n in names) + 60)
    return {n: (p, folders[n]) for n, p in zip(names, procs)}
