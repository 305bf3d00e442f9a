"""Reproducer server: the gateway's CaServer (real PV map), posting like the running-gun test,
with caproto instrumented: every EventAddRequest / EventCancel / EventsOff/On / ClearChannel and
every EventAddResponse sent, per (client port, subscription id), logged as JSON lines.

    python repro_server.py LOGFILE [RATE_HZ]
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time

LOG = open(sys.argv[1], "w", buffering=1)
RATE = float(sys.argv[2]) if len(sys.argv) > 2 else 5.0
_lock = threading.Lock()


def log(**kw):
    kw["t"] = time.time()
    with _lock:
        LOG.write(json.dumps(kw) + "\n")


import caproto as ca  # noqa: E402
from caproto.server import common  # noqa: E402

_orig_process = common.VirtualCircuit._process_command
_orig_send = common.VirtualCircuit.send


async def _process(self, command):
    port = self.circuit.address[1]
    if isinstance(command, (ca.EventAddRequest, ca.EventCancelRequest, ca.ClearChannelRequest)):
        try:
            chan = self.circuit.channels_sid[command.sid]
            name = chan.name
        except Exception:    # noqa: BLE001
            name = "?"
        log(ev=type(command).__name__, port=port, name=name, sid=command.sid,
            subid=getattr(command, "subscriptionid", None), dtype=str(getattr(command, "data_type", "")),
            mask=int(getattr(command, "mask", 0) or 0), events_on=self.events_on.is_set())
    elif isinstance(command, (ca.EventsOffRequest, ca.EventsOnRequest)):
        log(ev=type(command).__name__, port=port)
    out = await _orig_process(self, command)
    if isinstance(command, ca.EventAddRequest):
        log(ev="EventAddDone", port=port, subid=command.subscriptionid,
            in_ctx=any(s.subscriptionid == command.subscriptionid and s.circuit is self
                       for subs in self.context.subscriptions.values() for s in subs))
    return out


async def _send(self, *commands):
    port = self.circuit.address[1]
    for c in commands:
        if isinstance(c, ca.EventAddResponse):
            log(ev="EventAddResponse", port=port, subid=c.subscriptionid)
    return await _orig_send(self, *commands)


common.VirtualCircuit._process_command = _process
common.VirtualCircuit.send = _send

from rfgun_ros.bridge.ca_server import CaServer  # noqa: E402
from rfgun_ros.bridge.signal_map import Update, load_signal_map  # noqa: E402

smap = load_signal_map()
port = int(os.environ["EPICS_CA_SERVER_PORT"])
srv = CaServer(smap, interfaces=["127.0.0.1"], port=port, beacon_port=port + 1)
srv.start()
print("SERVING", port, flush=True)
names = {n: smap.prefix + n for n in ("T_G", "TICK:TIME", "T_1", "SP", "T_CW", "T_4", "VALVE:RBV", "LLRF:PFOR")}
k = 0
try:
    while True:
        t = time.time()
        items = [(names["T_G"], Update(61.35 + 0.001 * (k % 7))), (names["TICK:TIME"], Update(k * 1.0)),
                 (names["T_1"], Update(40.0 + 0.01 * (k % 3))), (names["SP"], Update(61.35 + 0.0004 * min(k, 50))),
                 (names["T_CW"], Update(30.0 + 0.01 * (k % 5))), (names["T_4"], Update(35.0 + 0.01 * (k % 4))),
                 (names["VALVE:RBV"], Update(0.3 + 0.001 * (k % 9))), (names["LLRF:PFOR"], Update(2e3 + k % 11))]
        srv.post([(n, u) for n, u in items if n in srv.filters], t)
        k += 1
        time.sleep(1.0 / RATE)
except KeyboardInterrupt:
    pass
finally:
    log(ev="stats", counts=srv.counts)
