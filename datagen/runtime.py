"""Starting (or joining) Ray for a job: the one place that calls `ray.init`.

Without an address the job gets its **own** in-process local cluster (`ray.init(address="local")`):
never a cluster that happens to run on the machine (a plain `ray.init()` joins whatever
`RAY_ADDRESS` or `/tmp/ray/ray_current_cluster` points at, i.e. another job's workers and venv).
That cluster is bound to the loopback interface: Ray 2.61 turns `_node_ip_address="127.0.0.1"`
into the machine's routable IP (`services.resolve_ip_for_localhost`) and then binds GCS, raylet,
workers and agents to all interfaces; with `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0` (read at import
into `ray_constants.ENABLE_RAY_CLUSTER`) its node IP stays 127.0.0.1 and every server listens on
127.0.0.1 only. The setting is in force only while `ray.init` starts the cluster (the processes
inherit it) and is restored afterwards.

The loopback-only local cluster and its reaper live in :mod:`core.local_ray` (so `mpigen plan
--workers N`, below datagen, starts the same cluster). When the driver is SIGKILLed, Ray's own fate-sharing stops GCS, raylet and workers at once, but
the dashboard and runtime-env agents first try to report the raylet's death to the (dead) GCS
for 60 s. A small reaper process (`python -m core.local_ray`) therefore holds a pipe from the
driver; when the pipe closes (the driver ended, however) it SIGKILLs the processes of this
cluster that are still alive, identified by pid *and* start time (never a recycled pid).

With `--address` the job joins that cluster; a `host:port` address is probed first (TCP,
`ADDRESS_PROBE_TRIES` tries, `ADDRESS_PROBE_TIMEOUT_S` each), so an unreachable address fails
in seconds with one line instead of Ray's endless reconnect loop.
"""

from __future__ import annotations

import contextlib
import functools
import socket
import time
from types import MappingProxyType

from core.errors import UsageError
from core.local_ray import LOOPBACK_ENV, shutdown_ray, start_local_ray  # noqa: F401 (re-exported)

#: TCP connection attempts to a `host:port` Ray address before giving up.
ADDRESS_PROBE_TRIES = 3
#: Seconds per attempt (and between attempts).
ADDRESS_PROBE_TIMEOUT_S = 1.0


#: Ray system config of a lean local cluster (lean_local_ray): actors get their workers when they are
#: created (the raylet prestarts one per CPU otherwise; with the driver's local solver one of them
#: idles all job long), no metrics export, no task events (the state API's task table), and local
#: socket connections retried every 10 ms (1,000 tries) instead of every 1,000 ms (10 tries): the
#: same 10 s budget, but a raylet whose object-store thread is not listening yet at its first try
#: (the cores busy with the local solver's warm-up) no longer sleeps a whole second before
#: registering (Ray's logs: 11 of 60 local starts here had that 1.0 s gap).
LEAN_SYSTEM_CONFIG = MappingProxyType({"prestart_worker_first_driver": False, "enable_metrics_collection": False,
                                       "task_events_report_interval_ms": 0,
                                       "raylet_client_connect_timeout_milliseconds": 10,
                                       "raylet_client_num_connect_attempts": 1000})


class RayAddressError(UsageError):
    """`--address` names no reachable Ray cluster (one line, exit 2, nothing written)."""


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of a `host:port` or `ray://host:port` address; None for 'auto' / 'local'."""
    text = address.strip()
    if text in ("auto", "local"):
        return None
    if "://" in text:
        scheme, text = text.split("://", 1)
        if scheme != "ray":
            raise RayAddressError(f"--address must be 'auto', 'host:port' or 'ray://host:port', got {address!r}")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RayAddressError(f"--address must be 'auto', 'host:port' or 'ray://host:port' (port 1..65535), "
                              f"got {address!r}")
    return host, int(port)


def check_address(address: str | None) -> None:
    """Fail fast when `address` is malformed or nothing listens there (bounded retries).

    Raises:
        RayAddressError: malformed, unresolvable or refusing connections after the retries.
    """
    if address is None:
        return
    hp = _host_port(address)
    if hp is None:
        return
    last = ""
    for attempt in range(ADDRESS_PROBE_TRIES):
        try:
            with socket.create_connection(hp, timeout=ADDRESS_PROBE_TIMEOUT_S):
                return
        except socket.gaierror as exc:
            raise RayAddressError(f"--address {address}: cannot resolve host {hp[0]!r} ({exc.strerror})") from None
        except OSError as exc:
            last = exc.strerror or type(exc).__name__
        if attempt + 1 < ADDRESS_PROBE_TRIES:
            time.sleep(ADDRESS_PROBE_TIMEOUT_S)
    raise RayAddressError(f"--address {address}: no Ray cluster reachable ({last}; {ADDRESS_PROBE_TRIES} tries "
                          f"over {ADDRESS_PROBE_TRIES * ADDRESS_PROBE_TIMEOUT_S:.0f} s); start one with "
                          f"`ray start --head` or leave --address out for a local cluster")


#: The reason a lean local cluster gives Ray for running its agents minimal (see lean_local_ray).
LEAN_MINIMAL_REASON = "mpigen lean local cluster (ray.lean_local): the dashboard's modules are not used"


@contextlib.contextmanager
def lean_local_ray(ray):
    """While in force, `ray.init` starts a local head node with only what a local job uses.

    - no autoscaler monitor (`RayParams.no_monitor`: a local cluster of fixed size) and no log
      monitor (`include_log_monitor`: it forwards worker output to the driver, which log_to_driver
      turns off);
    - no API server (`Node.start_api_server`: without the dashboard it loads only Ray's
      UsageStatsHead module, and usage stats are off in a cluster `ray.init` starts; about
      0.8 CPU-s of imports, and `ray.init` polls the GCS until it registers);
    - the dashboard agent started `--minimal` (as in a `pip install ray` without the dashboard
      extras: no HTTP server, no reporter module) and no import of the dashboard's optional
      dependencies in the driver (`ray._private.utils.get_dashboard_dependency_error`, aiohttp and
      friends: ≈ 0.3 CPU-s), by reporting them as unavailable;
    - the head waits for its raylet to register by polling the GCS's node table every 10 ms
      (`ray._private.services.get_node`, `_registered_then_get_node`): Ray's own call sleeps until
      its next 1 s retry, while the raylet registers ≈ 0.6 s after it is asked (later when the
      cores are busy, as with the driver's local solver warming up and solving beside it), so
      `ray.init` took 1.6 s or, on a busy box, 2.5 s; it takes ≈ 1.0 s (round 6).

    `ray.init` has no arguments for these: the four objects are wrapped for the duration and put
    back afterwards (a no-op on a Ray without them). GCS, raylet, the object store, the runtime-env
    and (minimal) dashboard agents and the workers are Ray's own. Pass LEAN_SYSTEM_CONFIG as
    `_system_config` with it. Ray's job-submission and state APIs (`ray job`, `ray list`) need the
    API server: a job run with the dashboard (`ray.include_dashboard`, `--dashboard`) has them.
    """
    import ray._private.node as node
    import ray._private.parameter as parameter
    import ray._private.services as services
    import ray._private.state as state
    import ray._private.utils as utils

    base = parameter.RayParams

    class LeanRayParams(base):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            if hasattr(self, "include_log_monitor") and hasattr(self, "no_monitor"):
                self.include_log_monitor, self.no_monitor = False, True

    def no_api_server(self, **_):
        self._webui_url = None  # noqa: SLF001 - what Node.start_api_server sets

    saved = [(parameter, "RayParams", base, LeanRayParams)]
    if hasattr(node.Node, "start_api_server"):
        saved.append((node.Node, "start_api_server", node.Node.start_api_server, no_api_server))
    if (hasattr(services, "get_node") and hasattr(services, "_get_gcs_client_options")
            and hasattr(state, "GlobalState") and hasattr(state.GlobalState, "node_table")):
        saved.append((services, "get_node", services.get_node,
                      functools.partial(_registered_then_get_node, services, state, services.get_node)))
    if hasattr(utils, "get_dashboard_dependency_error"):
        saved.append((utils, "get_dashboard_dependency_error", utils.get_dashboard_dependency_error,
                      lambda: ImportError(LEAN_MINIMAL_REASON)))
    for owner, name, _, lean in saved:
        setattr(owner, name, lean)
    try:
        yield
    finally:
        for owner, name, original, _ in saved:
            setattr(owner, name, original)


#: How often lean_local_ray's node wait looks at the GCS's node table [s], and for how long [s].
NODE_POLL_S, NODE_WAIT_S = 0.01, 30.0


def _registered_then_get_node(services, state, original, gcs_address: str, node_id: str):
    """Ray's `services.get_node` once `node_id` is in the GCS's node table (polled every
    NODE_POLL_S, at most NODE_WAIT_S; then Ray's call answers at once). Any error of the poll
    leaves the wait to Ray's own call."""
    try:
        gs = state.GlobalState()
        gs._initialize_global_state(services._get_gcs_client_options(gcs_address))  # noqa: SLF001
        deadline = time.monotonic() + NODE_WAIT_S
        while time.monotonic() < deadline:
            if any(row.get("NodeID") == node_id for row in gs.node_table()):
                break
            time.sleep(NODE_POLL_S)
    except Exception:  # noqa: BLE001 - Ray internals: fall back to Ray's own wait
        pass
    return original(gcs_address, node_id)


def init_ray(config, address: str | None):
    """Start or join Ray for a job.

    Args:
        config: the datagen.config.JobConfig (its `ray` section: num_cpus, include_dashboard,
            lean_local: without the dashboard, a lean local cluster, see lean_local_ray).
        address: None: an explicit in-process local cluster on 127.0.0.1; otherwise the cluster
            to join ('auto', 'host:port', 'ray://host:port').

    Returns:
        (ray module, dashboard URL or None). Call `shutdown_ray(ray)` when done.

    Raises:
        RayAddressError: `address` is unreachable (checked before ray.init).
    """
    check_address(address)
    import ray

    kwargs = dict(log_to_driver=False, configure_logging=True, logging_level="WARNING")
    if address:
        try:
            ctx = ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise RayAddressError(f"--address {address}: cannot join the Ray cluster: "
                                  f"{str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}"
                                  ) from None
    elif config.ray.lean_local and not config.ray.include_dashboard:
        with lean_local_ray(ray):
            ctx = start_local_ray(ray, num_cpus=config.ray.num_cpus, include_dashboard=False,
                                  _system_config=dict(LEAN_SYSTEM_CONFIG))
    else:
        ctx = start_local_ray(ray, num_cpus=config.ray.num_cpus, include_dashboard=config.ray.include_dashboard)
    url = getattr(ctx, "dashboard_url", None) or None
    if url and not url.startswith("http"):
        url = "http://" + url
    return ray, url
