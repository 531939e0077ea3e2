"""A policy server for a GPU box, and the protocol it speaks with `RemotePolicy`.

A lab whose robot PC has no GPU runs ``dexfruit serve --checkpoint DIR`` on a GPU box and
``dexfruit deploy --policy-server HOST:PORT`` on the robot PC: the 10 Hz loop, the safety
layer and the robot stay on the robot PC, and only observation windows and action chunks
cross the network (`dexfruit.runtime.policy_client.RemotePolicy`).

The protocol, schema 1: one TCP connection per client, a request then its reply, repeated.
Each message is one frame::

    MAGIC (4 bytes) | header length (uint32, big-endian) | body length (uint32) | header | body

The header is a UTF-8 JSON object, ``{"schema": 1, "type": ..., "token": ...}``; the body is
empty or an ``.npz`` archive written by numpy and read with ``allow_pickle=False``. Requests:
``hello`` (reply: `PolicySummary` under ``"policy"``), ``reset`` (``"seed"``: int or null)
and ``predict`` (body: each observation key stacked over the window, (T, ...) with
1 <= T <= n_obs_steps; reply body: ``actions``, every action from now on, (horizon -
n_obs_steps + 1, 10) float64, as `Policy.predict_ahead`). A reply's
header holds ``"ok": true``, or ``"ok": false`` with an ``"error"`` code of `ERRORS` and a
``"message"`` (and ``"closing": true`` when the server then closes the connection). A
request that fails before its body is read (bad magic, too large, bad header, wrong schema,
wrong token) is answered and its connection closed, its body unread (a peer that has
already sent more may see the connection reset before the reply: `RemotePolicy` checks the
size limit before sending); a bad observation is answered and the connection stays open.

Written on the standard library (socketserver, struct, json) and numpy's ``.npz``: no
pickle anywhere, since unpickling runs code chosen by whoever can reach the port (LeRobot's
gRPC policy server pickles its payloads and must stay on loopback), and no new dependency
(pyzmq or gRPC would add one for what this file does).
"""

from __future__ import annotations

import hmac
import io
import ipaddress
import json
import logging
import socket
import socketserver
import struct
import sys
import threading
import zipfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dexfruit import __version__
from dexfruit.rotations import POSE_DIM
from dexfruit.runtime.config import ServeConfig
from dexfruit.tactile import TACTILE_KEYS, reference_key

if TYPE_CHECKING:
    from dexfruit.policy.inference import Policy

logger = logging.getLogger(__name__)

SCHEMA = 1
"""Version of the protocol; a request of another version gets an error reply."""
MAGIC = b"DXFP"
"""First bytes of every frame: anything else (an HTTP request, noise) is refused at once."""
PREFIX = struct.Struct(">4sII")
MAX_HEADER_BYTES = 64 * 1024
"""Largest JSON header either side accepts (a header holds a few short fields)."""
REQUESTS = ("hello", "reset", "predict")
ERRORS = ("malformed", "version", "too_large", "unauthorized", "timeout", "bad_request", "failed")
"""Error codes of a reply: the last is the policy failing on a valid request (logged)."""


class ProtocolError(ValueError):
    """A message the server (or client) refuses; ``fatal``: its connection is closed after
    the error reply, because the stream can no longer be trusted to be in step."""

    def __init__(self, code: str, message: str, fatal: bool = False) -> None:
        super().__init__(message)
        self.code, self.fatal = code, fatal


@dataclass(frozen=True)
class PolicySummary:
    """What ``hello`` tells a client about the served policy; `RemotePolicy.config`."""

    variant: str
    n_obs_steps: int
    horizon: int
    n_action_steps: int
    image_size: int
    """Side (px) the policy resizes every image to."""
    keys: dict[str, dict[str, Any] | None]
    """Observation keys the policy reads -> ``{"shape", "dtype"}`` of its training data
    (None where the checkpoint recorded none, e.g. the tactile references)."""
    action_dim: int
    max_message_bytes: int
    """Largest request the server accepts; the client checks before sending."""
    device: str
    server: str


def encode(header: Mapping[str, Any], arrays: Mapping[str, np.ndarray] | None = None) -> bytes:
    """One frame: ``header`` as JSON (``schema`` added) and ``arrays`` as an ``.npz`` body."""
    head = json.dumps({"schema": SCHEMA, **header}).encode()
    body = b""
    if arrays:
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        body = buffer.getvalue()
    return PREFIX.pack(MAGIC, len(head), len(body)) + head + body


def recv_exactly(sock: socket.socket, n: int) -> bytes:
    """``n`` bytes from ``sock``; `ConnectionError` when the peer closes first."""
    buffer = bytearray(n)
    view, got = memoryview(buffer), 0
    while got < n:
        k = sock.recv_into(view[got:])
        if k == 0:
            raise ConnectionError(f"connection closed after {got} of {n} bytes")
        got += k
    return bytes(buffer)


def read_head(sock: socket.socket, max_body: int) -> tuple[dict[str, Any], int]:
    """A frame's header and its body's length, checked before the body is read."""
    magic, head_len, body_len = PREFIX.unpack(recv_exactly(sock, PREFIX.size))
    if magic != MAGIC:
        raise ProtocolError("malformed", f"not a DexFruit frame (starts {magic!r})", fatal=True)
    if head_len > MAX_HEADER_BYTES or body_len > max_body:
        raise ProtocolError(
            "too_large",
            f"message of {head_len} + {body_len} bytes, over the limit of "
            f"{MAX_HEADER_BYTES} + {max_body}",
            fatal=True,
        )
    try:
        header = json.loads(recv_exactly(sock, head_len))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ProtocolError("malformed", f"header is not JSON: {err}", fatal=True) from err
    if not isinstance(header, dict):
        raise ProtocolError("malformed", "header is not a JSON object", fatal=True)
    if header.get("schema") != SCHEMA:
        raise ProtocolError(
            "version",
            f"schema {header.get('schema')!r}, but this side speaks schema {SCHEMA} "
            f"(dexfruit {__version__})",
            fatal=True,
        )
    return header, body_len


def decode_arrays(body: bytes, max_bytes: int) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` body, refusing pickled objects and archives that would
    unpack to more than ``max_bytes`` (a compressed archive can claim far more)."""
    if not body:
        return {}
    try:
        with zipfile.ZipFile(io.BytesIO(body)) as archive:
            unpacked = sum(info.file_size for info in archive.infolist())
        if unpacked > max_bytes:
            raise ProtocolError("too_large", f"body unpacks to {unpacked} bytes (> {max_bytes})")
        with np.load(io.BytesIO(body), allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except ProtocolError:
        raise
    except Exception as err:  # untrusted bytes: whatever numpy or zipfile raise is a bad body
        raise ProtocolError("bad_request", f"body is not a numpy .npz archive: {err}") from err


def receive(sock: socket.socket, max_body: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One whole frame: its header and its body's arrays (the client reads replies so)."""
    header, body_len = read_head(sock, max_body)
    return header, decode_arrays(recv_exactly(sock, body_len), max_body)


def read_token(path: str | Path) -> str:
    """The shared token in ``path`` (surrounding whitespace ignored)."""
    token = Path(path).read_text().strip()
    if not token:
        raise ValueError(f"token file {path} is empty")
    return token


def exposure_warning(host: str, token: str | None) -> str | None:
    """Why listening on ``host`` is unsafe, or None: any address but loopback lets the
    network drive the robot's policy, which it must not do without a token."""
    if token is not None or host == "localhost":
        return None
    try:
        if ipaddress.ip_address(host).is_loopback:
            return None
    except ValueError:  # a host name: assume it is reachable
        pass
    return (
        f"WARNING: serving on {host}, reachable from the network, WITHOUT a token: anyone "
        "who reaches this port can ask for actions and reset the policy. Give --token-file, "
        "or keep the default 127.0.0.1 and reach it through an SSH tunnel."
    )


def summarize(policy: Policy, max_message_bytes: int) -> PolicySummary:
    """The ``hello`` reply for ``policy``."""
    from dexfruit.policy.preprocess import needed_keys

    trained = (policy.fingerprint or {}).get("keys", {})
    tactile_of = {reference_key(key): key for key in TACTILE_KEYS}
    keys = {
        key: trained.get(key) or trained.get(tactile_of.get(key, ""))
        for key in needed_keys(policy.config)
    }
    config = policy.config
    return PolicySummary(
        variant=config.variant,
        n_obs_steps=config.n_obs_steps,
        horizon=config.horizon,
        n_action_steps=config.n_action_steps,
        image_size=config.image_size,
        keys=keys,
        action_dim=POSE_DIM,
        max_message_bytes=max_message_bytes,
        device=str(policy.device),
        server=f"dexfruit {__version__}",
    )


class PolicyServer(socketserver.ThreadingTCPServer):
    """Answers ``hello``/``reset``/``predict`` for one `Policy`, one request at a time
    (a lock) for any number of clients. The clients share the policy's noise generator:
    for reproducible chunks run one client per server.

    ``serve_forever()`` serves; ``shutdown()`` (from another thread) stops it.
    """

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, policy: Policy, config: ServeConfig | None = None) -> None:
        self.config = config or ServeConfig()
        self.policy = policy
        self.token = read_token(self.config.token_file) if self.config.token_file else None
        self.max_bytes = int(self.config.max_message_mb * 1_000_000)
        self.summary = summarize(policy, self.max_bytes)
        self.lock = threading.Lock()
        super().__init__((self.config.host, self.config.port), _Handler)

    @property
    def address(self) -> str:
        """``host:port`` it listens on (the port the system picked when asked for 0)."""
        host, port = self.server_address[:2]
        return f"{host}:{port}"

    def authenticate(self, header: Mapping[str, Any]) -> None:
        """Refuse a request without the shared token (compared in constant time)."""
        if self.token is None:
            return
        given = header.get("token")
        if not isinstance(given, str) or not hmac.compare_digest(
            given.encode(), self.token.encode()
        ):
            raise ProtocolError("unauthorized", "missing or wrong token", fatal=True)

    def answer(
        self, header: Mapping[str, Any], arrays: dict[str, np.ndarray]
    ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The reply (header, arrays) to one authenticated request."""
        kind = header["type"]
        if kind == "hello":
            return {"ok": True, "policy": asdict(self.summary)}, {}
        if kind == "reset":
            seed = header.get("seed")
            if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
                raise ProtocolError("bad_request", f"seed must be an integer or null, not {seed!r}")
            with self.lock:
                self.policy.reset(seed)
            return {"ok": True}, {}
        window = self.window(arrays)
        with self.lock:
            try:
                actions = self.policy.predict_ahead(window)
            except (ValueError, KeyError) as err:  # observations unlike the training data
                raise ProtocolError("bad_request", str(err)) from err
        return {"ok": True}, {"actions": np.asarray(actions, dtype=np.float64)}

    def window(self, arrays: Mapping[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
        """A ``predict`` body -> the observation dicts `Policy.predict` takes."""
        keys = list(self.summary.keys)
        missing = [key for key in keys if key not in arrays]
        if missing:
            raise ProtocolError("bad_request", f"observation lacks keys {missing} (needs {keys})")
        shapes = {key: arrays[key].shape for key in keys}
        steps = {shape[0] if shape else 0 for shape in shapes.values()}
        if len(steps) != 1 or not 1 <= (n := steps.pop()) <= self.summary.n_obs_steps:
            raise ProtocolError(
                "bad_request",
                f"each key must hold 1 to {self.summary.n_obs_steps} steps, the same for all; "
                f"got {shapes}",
            )
        numeric = [key for key in keys if arrays[key].dtype.kind not in "biuf"]
        if numeric:
            raise ProtocolError("bad_request", f"keys {numeric} are not numeric arrays")
        return [{key: arrays[key][t] for key in keys} for t in range(n)]


class _Handler(socketserver.BaseRequestHandler):
    """One client's connection: requests in turn until it closes, stays silent past the
    read timeout, or sends something that ends it."""

    server: PolicyServer

    def handle(self) -> None:
        sock: socket.socket = self.request
        sock.settimeout(self.server.config.read_timeout_s)
        try:
            while self._serve_one(sock):
                pass
        except OSError as err:  # the client went away (reset, broken pipe, closed mid-message)
            logger.info("%s: connection ended: %s", self.client_address, err)

    def _serve_one(self, sock: socket.socket) -> bool:
        """Answer one request; False when the connection is done."""
        try:
            if not sock.recv(1, socket.MSG_PEEK):
                return False  # closed between requests
        except TimeoutError:
            return False  # silent between requests: the client reconnects when it needs to
        server = self.server
        try:
            header, body_len = read_head(sock, server.max_bytes)
            server.authenticate(header)
            if header.get("type") not in REQUESTS:
                raise ProtocolError(
                    "malformed", f"unknown request {header.get('type')!r}", fatal=True
                )
            arrays = decode_arrays(recv_exactly(sock, body_len), server.max_bytes)
            reply, out = server.answer(header, arrays)
        except ProtocolError as err:
            logger.warning("%s: %s: %s", self.client_address, err.code, err)
            reply, out = _error(err.code, str(err), err.fatal), {}
        except TimeoutError:
            message = f"message incomplete after {server.config.read_timeout_s} s"
            reply, out = _error("timeout", message, closing=True), {}
        except OSError:  # the client went away: `handle` ends the connection
            raise
        except Exception as err:  # the policy failed on a valid request: report, keep serving
            logger.exception("%s: the policy failed", self.client_address)
            reply, out = _error("failed", f"{type(err).__name__}: {err}", closing=False), {}
        sock.sendall(encode(reply, out))
        return not reply.get("closing", False)


def _error(code: str, message: str, closing: bool) -> dict[str, Any]:
    """An error reply's header; ``closing``: the server closes the connection after it."""
    return {"ok": False, "error": code, "message": message, "closing": closing}


def serve(checkpoint: str | Path, config: ServeConfig | None = None, device: str = "cpu") -> int:
    """Load ``checkpoint`` and serve it until Ctrl-C (`dexfruit serve`)."""
    from dexfruit.policy.inference import Policy

    config = config or ServeConfig()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    policy = Policy.load(checkpoint, device=device)
    with PolicyServer(policy, config) as server:
        warning = exposure_warning(config.host, server.token)
        if warning:
            print(f"\n{'!' * 78}\n{warning}\n{'!' * 78}\n", file=sys.stderr)
        summary, token = server.summary, "required" if server.token else "not required"
        print(f"serving {checkpoint} ({summary.variant} on {summary.device}), token {token}")
        print(f"listening on {server.address}: ready", flush=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            print("stopped", flush=True)
    return 0
