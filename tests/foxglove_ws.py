"""A client of the Foxglove WebSocket protocol, for the tests of holofc view: what the
Foxglove app does, spelled out (subprotocol foxglove.sdk.v1, JSON control messages,
binary message data), with protobuf messages decoded from the schemas the server
advertises (google.protobuf), JSON messages parsed. Keeps a transcript."""

from __future__ import annotations

import base64
import json
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, timeout_s: float = 10.0, subprotocols=None):
        self.ws = None
        t_end = time.monotonic() + timeout_s
        while True:
            try:
                self.ws = connect(url, subprotocols=list(subprotocols or SUBPROTOCOLS),
                                  open_timeout=2.0,
                                  max_size=None).__enter__()
                break
            except OSError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(0.1)
        self.transcript: list[str] = [f"connected {url} (subprotocol {self.ws.subprotocol})"]
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        self.statuses: list[dict] = []
        self.param_replies: list[dict] = []
        self._subs: dict[int, int] = {}       # subscription id -> channel id
        self._classes: dict[int, type] = {}
        self._next_sub = 1
        self.counts: dict[str, int] = {}

    def close(self) -> None:
        self.ws.close()

    # -- control ----------------------------------------------------------------------
    def _control(self, obj: dict) -> None:
        op = obj.get("op")
        if op == "serverInfo":
            self.server_info = obj
            self.transcript.append(f"serverInfo: capabilities {obj.get('capabilities')}")
        elif op == "advertise":
            for ch in obj["channels"]:
                self.channels[ch["id"]] = ch
                self.transcript.append(f"advertise {ch['topic']} ({ch['schemaName']}, "
                                       f"{ch['encoding']})")
        elif op == "status":
            self.statuses.append(obj)
            self.transcript.append(f"status level {obj.get('level')}: {obj.get('message')}")
        elif op == "parameterValues":
            self.param_replies.append(obj)

    def pump(self, timeout_s: float):
        """One message: ("control", obj) or ("data", topic, decoded, log_time_ns), or None."""
        try:
            raw = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return None
        if isinstance(raw, str):
            obj = json.loads(raw)
            self._control(obj)
            return ("control", obj)
        if raw[0] != OP_MESSAGE_DATA:
            return ("binary", raw[0])
        sub, t_ns = struct.unpack_from("<IQ", raw, 1)
        ch = self.channels[self._subs[sub]]
        msg = self.decode(ch, raw[13:])
        self.counts[ch["topic"]] = self.counts.get(ch["topic"], 0) + 1
        if self.counts[ch["topic"]] == 1:
            self.transcript.append(f"decoded {ch['topic']} ({ch['schemaName']}): "
                                   f"{json.dumps(msg)[:240]}")
        return ("data", ch["topic"], msg, t_ns)

    def wait_for(self, pred, timeout_s: float):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            m = self.pump(max(0.01, t_end - time.monotonic()))
            if m is not None and pred(m):
                return m
        raise TimeoutError("condition not met")

    def subscribe(self, topics) -> None:
        subs = []
        for cid, ch in self.channels.items():
            if ch["topic"] in topics and cid not in self._subs.values():
                self._subs[self._next_sub] = cid
                subs.append({"id": self._next_sub, "channelId": cid})
                self._next_sub += 1
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        topics = sorted(self.channels[s["channelId"]]["topic"] for s in subs)
        self.transcript.append(f"subscribe {topics}")

    def decode(self, ch: dict, payload: bytes):
        if ch["encoding"] == "json":
            return json.loads(payload)
        if ch["encoding"] != "protobuf":
            raise ValueError(f"encoding {ch['encoding']} not decoded here")
        cls = self._classes.get(ch["id"])
        if cls is None:
            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(ch["schemaName"]))
            self._classes[ch["id"]] = cls
        return json_format.MessageToDict(cls.FromString(payload),
                                         preserving_proto_field_name=True)

    # -- parameters -------------------------------------------------------------------
    def _param_request(self, obj: dict, timeout_s: float) -> dict:
        self.ws.send(json.dumps(obj))
        n = len(self.param_replies)
        self.wait_for(lambda m: len(self.param_replies) > n
                      and self.param_replies[-1].get("id") == obj["id"], timeout_s)
        return self.param_replies[-1]

    def get_parameters(self, names, rid: str, timeout_s: float = 10.0) -> dict:
        return self._param_request({"op": "getParameters", "parameterNames": list(names),
                                    "id": rid}, timeout_s)

    def set_parameters(self, params: dict, rid: str, timeout_s: float = 10.0) -> dict:
        n_status = len(self.statuses)
        reply = self._param_request({"op": "setParameters", "id": rid, "parameters": [
            {"name": k, "value": v} for k, v in params.items()]}, timeout_s)
        if len(self.statuses) == n_status:  # the status may follow the values
            try:
                self.wait_for(lambda m: len(self.statuses) > n_status, 2.0)
            except TimeoutError:
                pass
        # the status that says why (sent just before the values)
        reply = dict(reply, statuses=self.statuses[n_status:])
        self.transcript.append(f"setParameters {json.dumps(params)} -> "
                               f"{json.dumps(reply['parameters'])}; status "
                               f"{[s.get('message') for s in reply['statuses']]}")
        return reply

    def send_raw(self, data) -> None:
        self.ws.send(data)
