"""The [bus] table: ZeroMQ endpoints, CURVE keys, heartbeats.

Its own module, importing nothing heavy, so operator tools that need only the bus (`ttbot
status`) read it without the domain modules the rest of the schema imports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ttbot.config import load_table
from ttbot.errors import SchemaError
from ttbot.schema import param


@dataclass(frozen=True, kw_only=True)
class BusConfig:
    """ZeroMQ transport. Endpoints may use {runtime_dir}; tcp:// lets hosts be separate.

    CURVE (services/auth.py, services/transport.py): every tcp:// socket, the fsm's and the
    tracker's PUB (the arm's inputs) and the control sockets always; the other ipc:// sockets
    when curve_ipc is on.

    The dataflow is the wiring: a node names its inputs by topic, and the runtime subscribes to
    every service this table names for each (a second camera PC is one more name here)."""

    runtime_dir: str  # "" = $RUNTIME_DIRECTORY (systemd), else $XDG_RUNTIME_DIR/ttbot, else a temp dir
    keys_dir: str  # the CURVE key folder (ttbot keys init); may use {runtime_dir}
    curve_ipc: bool = True  # CURVE on the ipc:// sockets too
    sndhwm: int = param(100, ge=1, le=1_000_000)  # messages queued per subscriber before dropping
    rcvhwm: int = param(100, ge=1, le=1_000_000)  # messages queued per subscription before dropping
    heartbeat_period_s: float = param(0.5, ge=0.01, le=60.0)  # more often than 100 Hz is a busy loop, not a heartbeat
    heartbeat_timeout_s: float = param(2.0, gt=0.0, le=600.0)  # a service silent this long is stale
    endpoints: dict[str, str]  # service name -> the endpoint its PUB socket binds
    control_endpoints: dict[str, str]  # service name -> its control socket (ROUTER, operator keys only)
    plan_endpoint: str  # the strategy service's ROUTER
    dataflow: dict[str, tuple[str, ...]]  # topic -> the services that publish it (the wiring)

    def __post_init__(self) -> None:
        if self.heartbeat_timeout_s < 2.0 * self.heartbeat_period_s:
            raise SchemaError(
                "heartbeat_timeout_s", f"at least two heartbeat periods ({2.0 * self.heartbeat_period_s:g} s)",
                self.heartbeat_timeout_s,
            )  # fmt: skip
        if set(self.control_endpoints) != set(self.endpoints):
            raise SchemaError(
                "control_endpoints", f"one per service of bus.endpoints ({', '.join(self.endpoints)})",
                sorted(self.control_endpoints),
            )  # fmt: skip
        for topic, publishers in self.dataflow.items():
            unknown = [p for p in publishers if p not in self.endpoints]
            if unknown or not publishers:
                raise SchemaError(
                    f"dataflow.{topic}", f"one or more names of bus.endpoints ({', '.join(self.endpoints)})",
                    list(publishers),
                )  # fmt: skip
        seen: dict[str, str] = {}
        for key, address in [
            *((f"endpoints.{k}", v) for k, v in self.endpoints.items()),
            *((f"control_endpoints.{k}", v) for k, v in self.control_endpoints.items()),
            ("plan_endpoint", self.plan_endpoint),
        ]:
            problem = endpoint_problem(address)
            if problem:
                raise SchemaError(
                    key, f"a ZeroMQ endpoint ipc://PATH, tcp://HOST:PORT or inproc://NAME ({problem})", address
                )
            if address in seen:
                raise SchemaError(key, f"an endpoint of its own, not the one of {seen[address]}", address)
            seen[address] = key


def endpoint_problem(address: str) -> str:
    """What is wrong with a ZeroMQ endpoint ("" if nothing): its transport and its address."""
    scheme, sep, rest = address.partition("://")
    if not sep or scheme not in ("ipc", "tcp", "inproc"):
        return f"unknown transport {scheme!r}" if sep else "no transport"
    if not rest:
        return "no address"
    if scheme == "tcp":
        host, colon, port = rest.rpartition(":")
        if not colon or not host:
            return "no host:port"
        if port != "*" and not (port.isdigit() and 0 < int(port) < 65536):
            return f"port {port!r} is not 1-65535 or *"
    return ""


@dataclass(frozen=True)
class BusOnly:
    """The part of Config that operator commands reading only the bus get (`cfg.bus` either way)."""

    bus: BusConfig


def load_bus(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> BusConfig:
    """Only the [bus] table of the config's layers, validated (fast: for operator tools such as ttbot status)."""
    return load_table(BusConfig, files, sets, key="bus")
