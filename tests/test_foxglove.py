"""Foxglove live: a bench run and a recorded log on a Foxglove WebSocket server (foxglove-sdk), read by a
client that speaks the protocol by hand (REQ FGX-001..005; docs/viewing.md, "Foxglove live").

The client is the ``websockets`` package: it asks for the subprotocol the SDK speaks
(``foxglove.sdk.v1``, and the older name ``foxglove.websocket.v1``), reads the server's ``advertise``,
subscribes, and reads binary message data (opcode 1, subscription id, log time in ns, JSON). It
stops at ``ended`` on ``/rwdither/session``: everything the server sent before it has arrived.
"""
from __future__ import annotations

import asyncio
import json
import logging
import math
import socket
import struct
import threading
import time

import pytest
import websockets
from rwdither.fsw import config as cfgmod
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.interfaces import CycleInputs, CycleRecord, TachSample
from rwdither.fsw.telemetry.events_log import events_path_for, read_events
from rwdither.ground import foxglove as gf
from rwdither.ground.logs import read_log
from rwdither.tools.cli import main

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client(threading.Thread):
    """Subscribes to ``topics`` (and the session topic) and keeps every message, until ``ended``."""

    def __init__(self, url: str, topics: list[str], timeout_s: float = 120.0) -> None:
        super().__init__(daemon=True)
        self.url, self.topics, self.timeout_s = url, list(topics), timeout_s
        self.messages: dict[str, list[tuple[int, dict]]] = {t: [] for t in [*topics, gf.SESSION_TOPIC]}
        self.schemas: dict[str, dict] = {}
        self.subprotocol: str | None = None
        self.ended = False
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as e:  # noqa: BLE001 - the test reports it
            self.error = e

    async def _main(self) -> None:
        loop = asyncio.get_running_loop()
        end = loop.time() + self.timeout_s
        while True:                       # the server may not listen yet
            try:
                ws = await websockets.connect(self.url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=10)
                break
            except OSError:
                if loop.time() > end:
                    raise
                await asyncio.sleep(0.05)
        async with ws:
            self.subprotocol = ws.subprotocol
            chans: dict[str, dict] = {}
            want = list(self.messages)
            while not set(want) <= set(chans):
                m = json.loads(await asyncio.wait_for(ws.recv(), end - loop.time()))
                if m["op"] == "advertise":
                    chans.update({c["topic"]: c for c in m["channels"]})
            self.schemas = {t: json.loads(chans[t]["schema"]) for t in want}
            subs = {k + 1: t for k, t in enumerate(want)}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": k, "channelId": chans[t]["id"]} for k, t in subs.items()]}))
            while True:
                m = await asyncio.wait_for(ws.recv(), end - loop.time())
                if isinstance(m, bytes) and m[0] == 1:
                    sid, ts = struct.unpack_from("<IQ", m, 1)
                    d = json.loads(m[13:])
                    self.messages[subs[sid]].append((ts, d))
                    if subs[sid] == gf.SESSION_TOPIC and d["state"] == "ended":
                        self.ended = True
                        return


def _phase_logs(tmp_path):
    """The records, high-rate samples and events of every phase of a `--log hil.log.csv` bench run."""
    recs = [read_log(p) for p in sorted(tmp_path.glob("hil*.log.csv"))]
    hrs = [read_log(p) for p in sorted(tmp_path.glob("hil*.hr.csv"))]
    events = [e for p in sorted(tmp_path.glob("hil*.log.csv")) for e in read_events(events_path_for(p))]
    return recs, hrs, events


@pytest.fixture(scope="module")
def live_bench(tmp_path_factory):
    """A short emulated HIL bench run with --foxglove, one client subscribed before the run starts."""
    d = tmp_path_factory.mktemp("fox")
    port = free_port()
    topics = ["/vehicle", "/wheel/0", "/wheel/1", "/events", "/bench/high_rate"]
    client = Client(f"ws://127.0.0.1:{port}", topics)
    client.start()
    rc = main(["bench", "--emulated", "can", "--experiment", "zero-crossing", "--duration", "10", "--no-calibration",
               "--out", str(d / "out"), "--log", str(d / "hil.log.csv"), "--json",
               "--foxglove", str(port), "--foxglove-wait", "60"])
    client.join(60)
    return rc, client, d


def test_FGX_001_a_client_of_a_running_bench_receives_every_cycle(live_bench):
    """A Foxglove client subscribed to a running `--foxglove` bench (emulated, lockstep) receives
    every cycle's wheel message (as many as the phases' logs hold records), every high-rate sample
    and every event, each value exactly as logged, each log time the record's t_s in ns."""
    rc, client, d = live_bench
    assert rc == 0 and client.error is None and client.ended
    assert client.subprotocol in SUBPROTOCOLS
    recs, hrs, events = _phase_logs(d)
    assert len(recs) == 2 and {r.meta["phase"] for r in recs} == {"spin-up", "hil offset_dither"}
    m = client.messages
    assert len(m["/wheel/0"]) == sum(r.n_records for r in recs) > 0
    assert len(m["/vehicle"]) == sum(r.n_records for r in recs)
    hil = next(r for r in recs if r.meta["phase"].startswith("hil"))
    assert len(m["/wheel/1"]) == hil.n_records            # the roll wheel flies in the HIL phase only
    assert len(m["/bench/high_rate"]) == sum(h.n_records for h in hrs)
    assert len(m["/events"]) == len(events) > 0            # the spin-up's mode changes
    assert sorted((x["t_s"], x["cycle"], x["id"], x["name"]) for _, x in m["/events"]) == \
        sorted((e[1], e[0], e[2], e[3]) for e in events)
    # wheel 1's messages are the HIL log's columns, value for value (floats bit for bit)
    for f in m["/wheel/1"][0][1]:
        col = f if f in ("cycle", "t_s") else f"{f}_1"
        assert [x[f] for _, x in m["/wheel/1"]] == hil.data[col].tolist(), col
    assert [ts for ts, _ in m["/wheel/1"]] == [round(t * 1e9) for t in hil.data["t_s"].tolist()]
    hr_t = [t for h in hrs for t in h.data["t_s"].tolist()]
    assert sorted(x["t_s"] for _, x in m["/bench/high_rate"]) == sorted(hr_t)
    end = m[gf.SESSION_TOPIC][-1][1]
    assert end["state"] == "ended" and end["dropped"] == 0 and end["cycles"] == len(m["/wheel/0"])
    props = client.schemas["/wheel/0"]["properties"]
    assert props["tach_counts"]["type"] == "integer" and "[N-m]" in props["cmd_torque_nm"]["description"]


def _record(fs, k: int) -> CycleRecord:
    """Cycle ``k`` of ``fs`` as the loop hands it to its sinks (its events drained into the record)."""
    inp = CycleInputs(0.2 * k, [TachSample(0.2 * k, 40, 0, k)])
    out = fs.step(inp)
    return CycleRecord(inp, out, 0, 0.0, tuple(fs.events.drain()), fs.snapshot)


def test_FGX_002_the_sink_never_waits_a_full_queue_drops_and_counts(caplog):
    """With the publisher stalled, the loop's on_cycle calls return at once: the queue takes
    queue_max cycles and every further cycle is dropped, counted and warned about; the rest is
    published at the close, and the session's end says how many were dropped."""
    server = gf.LiveServer("127.0.0.1", 0)
    entered, release = threading.Event(), threading.Event()
    real = server.publish_values

    def stalled(*a):
        entered.set()
        assert release.wait(60)
        real(*a)
    server.publish_values = stalled
    sink = gf.FoxgloveSink(server, n_wheels=1, queue_max=8)
    fs = FlightSoftware(FlightTables.from_config(cfgmod.load(), attitude=False), 1)
    sink.on_cycle(_record(fs, 0))
    assert entered.wait(60)                           # the publisher holds cycle 0
    with caplog.at_level(logging.WARNING, logger="rwdither.ground.foxglove"):
        for k in range(1, 41):
            sink.on_cycle(_record(fs, k))
    assert sink.cycles == 41 and sink.dropped == 40 - 8
    assert any("dropped" in r.getMessage() for r in caplog.records)
    server.publish_values = real
    release.set()
    sink.close()
    assert sink.published >= 9 * 2 and sink.errors == 0      # /vehicle and /wheel/0 of each cycle kept


def test_FGX_003_play_log_plays_a_recorded_log_in_its_time_base(live_bench):
    """play_log(path, host, port, speed) publishes a recorded bench log (record, events, high-rate
    stream beside it) on the export's channels, every record and sample, in log-time order."""
    _, _, d = live_bench
    log = read_log(d / "hil.log.csv")
    hr = read_log(d / "hil.hr.csv")
    port = free_port()
    client = Client(f"ws://127.0.0.1:{port}", ["/vehicle", "/wheel/2", "/bench/high_rate"])
    client.start()
    urls = []
    res = gf.play_log(str(d / "hil.log.csv"), "127.0.0.1", port, math.inf, wait_for_client_s=60, linger_s=60,
                      on_ready=urls.append)
    client.join(60)
    assert client.error is None and client.ended and urls == [f"ws://127.0.0.1:{port}"] and not res.stopped
    assert res.records == log.n_records and res.messages["/bench/high_rate"] == hr.n_records
    m = client.messages
    assert [x["cycle"] for _, x in m["/vehicle"]] == log.data["cycle"].tolist()
    assert [x["cmd_torque_nm"] for _, x in m["/wheel/2"]] == log.data["cmd_torque_nm_2"].tolist()
    assert [x["reaction_torque_nm"] for _, x in m["/bench/high_rate"]] == hr.data["reaction_torque_nm"].tolist()
    times = [ts for ts, _ in m["/bench/high_rate"]]
    assert times == sorted(times) and times[0] == round(hr.data["t_s"][0] * 1e9)
    with pytest.raises(ValueError, match="speed"):
        gf.play_log(str(d / "hil.log.csv"), speed=0.0)


def test_FGX_004_every_sink_of_the_loop_sees_each_cycles_events_once():
    """The loop drains the flight code's events into each cycle's record: the Foxglove sink and a
    record-keeping sink beside it (in either order) both get every event of every cycle, once."""
    from rwdither.fsw.clock import SimClock
    from rwdither.fsw.loop import FlightLoop
    from rwdither.fsw.telemetry.recorder import RecordSink

    class Backend:
        done = False

        def __init__(self, fs) -> None:
            self.fs, self.k = fs, 0

        def sample(self, i, t_s):
            return CycleInputs(t_s, [TachSample(t_s, 40, 0, self.k)])

        def apply(self, i, out):
            if self.k % 3 == 0:              # an event of this cycle besides the flight code's own
                self.fs.events.records.append((out.commands[0].t_s, 99, "TEST_EVENT", 0, f"cycle {self.k}"))
            self.k += 1

        def advance(self, t_s, period_s):
            pass

    for keep_first in (True, False):
        server = gf.LiveServer("127.0.0.1", 0)
        sent: list[tuple] = []
        server.publish_values = lambda topic, values, ns, sent=sent: sent.append((topic, tuple(values)))
        sink = gf.FoxgloveSink(server, n_wheels=1)
        keep = RecordSink(1)
        fs = FlightSoftware(FlightTables.from_config(cfgmod.load(), attitude=False), 1)
        loop = FlightLoop(fs, Backend(fs), SimClock(0.0), 5.0, sinks=[keep, sink] if keep_first else [sink, keep])
        loop.run(30)
        sink.close()
        server.close()
        got = [v for t, v in sent if t == "/events"]
        assert len(keep.events) >= 10 and sum(e[2] == "TEST_EVENT" for e in keep.events) == 10
        assert got == [(c, *e) for c, e in keep.cycle_events], keep_first
        assert fs.events.records == []         # nothing left behind in the flight code


def test_FGX_005_a_port_in_use_is_one_line_exit_2(tmp_path, capsys):
    """--foxglove on a port already in use ends the bench with one line naming it, exit 2."""
    other = gf.LiveServer("127.0.0.1", 0)
    try:
        rc = main(["bench", "--emulated", "serial", "--experiment", "coastdown", "--duration", "2",
                   "--foxglove", str(other.port), "--out", str(tmp_path)])
    finally:
        other.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"cannot listen on 127.0.0.1:{other.port}" in err[0], err


def test_FGX_009_a_first_subscription_waits_for_the_clients_further_ones():
    """A client subscribes to its channels one after another: waiting for a subscriber returns only
    once no further subscription has come for a moment, so a run started then misses none of them
    (a play started on the first alone lost the session's end under load)."""
    server = gf.LiveServer("127.0.0.1", 0)
    try:
        lis = server._listener
        ch = [type("SdkChannel", (), {"id": k})() for k in (1, 2, 3)]        # what the SDK's callbacks get

        class ServerChannel:                                                   # what the server keeps
            def __init__(self, k):
                self.k = k

            def id(self):
                return self.k

            def close(self):
                pass
        cl = type("SdkClient", (), {"id": 7})()
        saved = server._channels
        server._channels = {f"/t{k}": (ServerChannel(k), None, None) for k in (1, 2, 3)}
        done = []

        def subscribe_slowly():
            for c in ch:
                lis.on_subscribe(cl, c)
                time.sleep(0.1)
        t = threading.Thread(target=subscribe_slowly)
        t.start()
        assert server.wait_for_subscriber(10.0)
        done.append(len(lis.subs))
        t.join()
        assert done == [3]
        assert not server.wait_for_subscriber(0.0, lambda topic: topic == "/none")
        server._channels = saved
    finally:
        server.close()
