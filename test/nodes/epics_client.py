"""Independent Channel Access client of the gateway tests and bench: pyepics (the EPICS C library
libca it bundles), run as its own process so each test's CA environment (EPICS_CA_ADDR_LIST,
EPICS_CA_SERVER_PORT, ...) is read by a fresh libca. Prints JSON on stdout.

    python epics_client.py get NAME...            value, alarm, metadata, access of each PV
    python epics_client.py monitor SECONDS NAME...   every monitor callback (prints READY first)
    python epics_client.py watch SECONDS NAME...  the same, ending early when stdin closes
    python epics_client.py put NAME VALUE         put with completion callback: the CA status
    python epics_client.py toggle NAME...         connect every PV, then one command per stdin line:
                                                  'on' subscribes to all (monitors), 'off' clears
                                                  the subscriptions (channels stay connected);
                                                  answers each with a line 'ON' / 'OFF'; at EOF
                                                  prints the number of callbacks (the bench's
                                                  in-run on/off blocks)
    python epics_client.py stall NAME...          subscribe, then block libca's callback thread
                                                  for good (a stalled client; prints READY)
    python epics_client.py serve                  one JSON request per stdin line ({"op": "get",
                                                  "names": [...]} or {"op": "put", "name": N,
                                                  "value": V}), one JSON answer per stdout line:
                                                  one libca context for a whole test

Not a test module (no test_ prefix); no rclpy.
"""
from __future__ import annotations

import ctypes
import json
import os
import select
import sys
import threading
import time

import epics
from epics import ca, dbr

CONNECT_S = float(os.environ.get("RFGUN_CA_CONNECT_S", "10"))   # the bench allows more on a loaded host


def _connect(names):
    pvs = [epics.PV(n, form="ctrl", auto_monitor=False) for n in names]
    for pv in pvs:
        if not pv.wait_for_connection(timeout=CONNECT_S):
            raise SystemExit(f"{pv.pvname}: not connected within {CONNECT_S} s")
    return pvs


def cmd_get(names) -> dict:
    out = {}
    for pv in _connect(names):
        ctrl = pv.get_ctrlvars() or {}
        value = pv.get(use_monitor=False, as_string=pv.type in ("ctrl_enum", "enum", "ctrl_char", "char"))
        pv.get_timevars()
        if hasattr(value, "tolist"):
            value = value.tolist()
        out[pv.pvname] = {
            "value": value, "severity": pv.severity, "status": pv.status, "type": pv.type,
            "units": ctrl.get("units"), "precision": ctrl.get("precision"),
            "upper_alarm_limit": ctrl.get("upper_alarm_limit"), "upper_warning_limit": ctrl.get("upper_warning_limit"),
            "lower_warning_limit": ctrl.get("lower_warning_limit"), "lower_alarm_limit": ctrl.get("lower_alarm_limit"),
            "enum_strs": list(ctrl.get("enum_strs") or []),
            "read_access": pv.read_access, "write_access": pv.write_access, "timestamp": pv.timestamp}
    return out


def cmd_monitor(seconds: float, names, until_eof: bool = False) -> dict:
    events = {n: [] for n in names}
    lock = threading.Lock()

    def cb(pvname=None, value=None, severity=None, status=None, timestamp=None, **_kw):
        t = time.time()
        if hasattr(value, "tolist"):
            value = value.tolist()
        with lock:
            events[pvname].append([value, severity, status, t, timestamp])

    pvs = [epics.PV(n, form="time", auto_monitor=True, callback=cb) for n in names]
    for pv in pvs:
        if not pv.wait_for_connection(timeout=CONNECT_S):
            raise SystemExit(f"{pv.pvname}: not connected within {CONNECT_S} s")
    # READY only once every subscription delivered its first value. pyepics makes a PV's
    # subscription in its connection callback (libca's callback thread; PV.__on_connect ->
    # _check_auto_monitor -> ca.create_subscription), after it marked the PV connected. libca only
    # queues the request there: it goes out at the next flush, and the flush pyepics tries in that
    # thread (ca.poll: ca_pend_event, ca_pend_io) is refused inside a callback (ECA_EVDISALLOW). Once
    # every PV is connected this thread made no CA call, so a subscription queued after its last
    # poll was never sent (the last PV, RFGUN:SP, in three suite runs). Flushed here until all arrived.
    end = time.monotonic() + CONNECT_S
    while True:
        ca.flush_io()
        with lock:
            waiting = [pv.pvname for pv in pvs if not events[pv.pvname]]
        if not waiting:
            break
        if time.monotonic() > end:
            raise SystemExit(f"no first monitor value within {CONNECT_S} s: {waiting}")
        time.sleep(0.02)
    print("READY", flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if until_eof:
            ready, _, _ = select.select([sys.stdin], [], [], 0.05)
            if ready and not sys.stdin.readline():
                break
        else:
            time.sleep(0.05)
    time.sleep(0.2)      # callbacks of updates already on their way
    with lock:
        return {"events": events}


def cmd_stall(names) -> dict:
    """A client that stops reading: the first monitor callback never returns, so libca stops
    reading its socket and the server's TCP send buffer to it fills up."""
    block, armed = threading.Event(), threading.Event()
    seen = set()

    def cb(pvname=None, **_kw):
        if armed.is_set():      # once every PV has its subscription (connections use the same thread)
            block.wait()
        seen.add(pvname)

    pvs = [epics.PV(n, auto_monitor=True, callback=cb) for n in names]
    for pv in pvs:
        if not pv.wait_for_connection(timeout=CONNECT_S):
            raise SystemExit(f"{pv.pvname}: not connected within {CONNECT_S} s")
    end = time.monotonic() + CONNECT_S
    while len(seen) < len(pvs):     # subscriptions queued in libca's callback thread: sent (see cmd_monitor)
        ca.flush_io()
        if time.monotonic() > end:
            raise SystemExit(f"no first monitor value within {CONNECT_S} s: {sorted(set(names) - seen)}")
        time.sleep(0.02)
    armed.set()
    print("READY", flush=True)
    while True:
        time.sleep(1.0)


def cmd_toggle(names) -> dict:
    """Monitors switched on and off from stdin (prints READY once connected, monitors off)."""
    count = [0]
    lock = threading.Lock()

    def cb(**_kw):
        with lock:
            count[0] += 1

    pvs = [epics.PV(n, form="time", auto_monitor=False, callback=cb) for n in names]
    for pv in pvs:
        if not pv.wait_for_connection(timeout=CONNECT_S):
            raise SystemExit(f"{pv.pvname}: not connected within {CONNECT_S} s")
    print("READY", flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd not in ("on", "off"):
            raise SystemExit(f"toggle: unknown command {cmd!r} (on, off)")
        for pv in pvs:
            pv.auto_monitor = cmd == "on"       # create / clear the subscription (pyepics PV)
        ca.flush_io()
        print(cmd.upper(), flush=True)
    with lock:
        return {"callbacks": count[0]}


def cmd_put(name: str, value: str) -> dict:
    chid = ca.create_channel(name, connect=False, auto_cb=False)
    if not ca.connect_channel(chid, timeout=CONNECT_S):
        raise SystemExit(f"{name}: not connected within {CONNECT_S} s")
    ftype = ca.field_type(chid)
    done = threading.Event()
    result = {}

    def on_put(args):
        result["status"] = int(args.status)
        done.set()

    callback = dbr.make_callback(on_put, dbr.event_handler_args)
    if ftype == dbr.ENUM:
        data = (ctypes.c_ushort * 1)(int(value))
    elif ftype == dbr.STRING:
        data = (dbr.string_t * 1)()
        data[0].value = value.encode()
    else:
        data = (ctypes.c_double * 1)(float(value))
        ftype = dbr.DOUBLE
    ret = ca.libca.ca_array_put_callback(ftype, 1, chid, data, callback, None)
    if ret != dbr.ECA_NORMAL:
        return {"sent": False, "status": int(ret), "message": ca.message(ret)}
    ca.flush_io()
    end = time.monotonic() + CONNECT_S
    while not done.is_set() and time.monotonic() < end:
        ca.pend_event(0.02)
    if not done.is_set():
        return {"sent": True, "status": None, "message": "no put completion"}
    return {"sent": True, "status": result["status"], "message": ca.message(result["status"]),
            "normal": result["status"] == dbr.ECA_NORMAL}


def cmd_serve() -> int:
    """Answer requests from stdin until it closes (prints READY first)."""
    print("READY", flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        try:
            if req["op"] == "get":
                out = {"ok": True, "result": cmd_get(req["names"])}
            elif req["op"] == "put":
                out = {"ok": True, "result": cmd_put(req["name"], str(req["value"]))}
            else:
                out = {"ok": False, "error": f"unknown op {req['op']!r}"}
        except SystemExit as exc:      # not connected within CONNECT_S
            out = {"ok": False, "error": str(exc)}
        print(json.dumps(out), flush=True)
    return 0


def main(argv) -> int:
    cmd = argv[0]
    if cmd == "serve":
        return cmd_serve()
    if cmd == "get":
        out = cmd_get(argv[1:])
    elif cmd == "monitor":
        out = cmd_monitor(float(argv[1]), argv[2:])
    elif cmd == "watch":
        out = cmd_monitor(float(argv[1]), argv[2:], until_eof=True)
    elif cmd == "stall":
        out = cmd_stall(argv[1:])
    elif cmd == "toggle":
        out = cmd_toggle(argv[1:])
    elif cmd == "put":
        out = cmd_put(argv[1], argv[2])
    else:
        raise SystemExit(f"unknown command {cmd!r}")
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
