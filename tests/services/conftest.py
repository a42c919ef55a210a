"""A private runtime folder with the CURVE keys of every service and the operator tools."""

from __future__ import annotations

import gc
import threading
import time
from dataclasses import replace

import pytest

from ttbot.services.auth import create_keys
from ttbot.services.registry import key_names
from ttbot.services.runtime import Service
from ttbot.services.transport import keys_dir
from ttbot.settings import Config


@pytest.fixture
def bus_cfg(cfg: Config, tmp_path) -> Config:
    """The default config on tmp_path (mode 0700) as the runtime folder, keys made there."""
    c = replace(cfg, bus=replace(cfg.bus, runtime_dir=str(tmp_path)))
    create_keys(keys_dir(c.bus), key_names())
    return c


def secured(ctx, bus, own: str):
    """The policy of the key pair `own` (close() it before ctx.term(): it may run a ZAP thread in ctx)."""
    from ttbot.services.transport import Security

    return Security.of(bus, own)


def run_with(service: Service, feeder, stop_after_s: float = 0.3) -> list:
    """Run the service's loop here while feeder() runs in a thread; stop stop_after_s after it returns."""
    result: list = []

    def feed():
        try:
            result.append(feeder())
        except BaseException as err:  # handed back to the test
            result.append(err)
        time.sleep(stop_after_s)
        service.loop.stop()

    thread = threading.Thread(target=feed)
    thread.start()
    try:
        service.run()
    finally:
        thread.join(30)
        gc.unfreeze()  # Service.run froze what the start-up built: this is the test process
    assert result, "the feeder did not finish"
    if isinstance(result[0], BaseException):
        raise result[0]
    return result[0]
