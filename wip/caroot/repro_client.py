"""Reproducer client: epics_client.py's watch, without the 'new channel' mitigation. Waits up to
WAIT s for every PV's first monitor callback and prints one JSON line: PVs without one, with
pyepics' state of each (connected, _monref, connection-callback times) and the client's TCP port.

    python repro_client.py WAIT NAME...

REPRO_FLUSH=1: ca.flush_io() once after every PV is connected (not enough: the subscription can be
queued after it). REPRO_LATE_FLUSH=1: on a miss, only ca.flush_io(), then REPRO_LINGER s: the missed
subscription reaches the server (its log) and its first callback comes ("late").
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time

import epics
from epics import ca

wait_s = float(sys.argv[1])
names = sys.argv[2:]
t0 = time.time()
first: dict = {}
ncb = {n: 0 for n in names}
conn_t: dict = {}
lock = threading.Lock()


def cb(pvname=None, value=None, **_kw):
    with lock:
        ncb[pvname] += 1
        first.setdefault(pvname, time.time() - t0)


def on_conn(pvname=None, conn=None, **_kw):
    # what libca answers to pyepics' poll() inside this (connection) callback: ECA_EVDISALLOW?
    rc = ca.libca.ca_pend_event(1e-5)
    conn_t.setdefault(pvname, []).append((conn, round(time.time() - t0, 4), threading.current_thread().name,
                                          ca.message(rc)))


pvs = [epics.PV(n, form="time", auto_monitor=True, callback=cb, connection_callback=on_conn) for n in names]
for pv in pvs:
    if not pv.wait_for_connection(timeout=10):
        print(json.dumps({"error": f"{pv.pvname} not connected"}), flush=True)
        raise SystemExit(1)
if os.environ.get("REPRO_FLUSH") == "1":     # the candidate fix: flush once every PV is connected
    ca.flush_io()
end = time.monotonic() + wait_s
while time.monotonic() < end:
    with lock:
        if len(first) == len(names):
            break
    time.sleep(0.01)


def my_ports(server_port: int) -> list[int]:
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    with open("/proc/net/tcp") as f:
        next(f)
        for line in f:
            parts = line.split()
            local, remote, inode = parts[1], parts[2], parts[9]
            if inode in inodes and int(remote.split(":")[1], 16) == server_port:
                out.append(int(local.split(":")[1], 16))
    return out


missing = [n for n in names if n not in first]
info = {}
for pv in pvs:
    if pv.pvname in missing:
        evid = pv._monref[2].value if pv._monref is not None else None
        info[pv.pvname] = {"connected": pv.connected, "monref": pv._monref is not None, "evid": evid,
                           "conn_cbs": conn_t.get(pv.pvname), "count": pv._args.get("count"),
                           "ftype": pv.ftype, "chid": pv.chid.value if pv.chid is not None else None}
print(json.dumps({"missing": missing, "info": info, "ports": my_ports(int(os.environ["EPICS_CA_SERVER_PORT"])),
                  "first": {k: round(v, 4) for k, v in first.items()},
                  "conn_first": {k: v[0][1] for k, v in conn_t.items()}}), flush=True)
# keep the channel a moment longer to see late callbacks
if missing and os.environ.get("REPRO_LATE_FLUSH") == "1":
    ca.flush_io()       # only a flush of libca's send queue, nothing else
time.sleep(float(os.environ.get("REPRO_LINGER", "0")))
if missing:
    with lock:
        late = {n: ncb[n] for n in missing}
    print(json.dumps({"late": late}), flush=True)
