"""The policy server on loopback: the same chunks as the local policy, `deploy` through it,
and a server that answers every bad message with an error and keeps serving."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from dexfruit.cli import main
from dexfruit.policy import Policy
from dexfruit.robot.safety import STOP_REASONS
from dexfruit.runtime.config import ServeConfig
from dexfruit.runtime.policy_client import PolicyServerError, RemotePolicy
from dexfruit.runtime.server import (
    MAGIC,
    PREFIX,
    PolicyServer,
    encode,
    exposure_warning,
    receive,
)

MODEL = Path(__file__).resolve().parents[1] / "models" / "strawberry" / "dexfruit"
TOKEN = "a-shared-secret"
SEED = 7
LIMIT_MB = 2.0
WAIT = 20.0
"""Seconds any socket of the test waits at most: a hung server fails the test, never hangs it."""


def _window(steps: int = 2) -> list[dict[str, np.ndarray]]:
    """An observation window shaped like the shipped policy's training data (96 px)."""
    rng = np.random.default_rng(0)
    refs = {k: rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) for k in ("left", "right")}
    window = []
    for t in range(steps):
        obs = {
            "wrist_rgb": rng.integers(0, 256, (96, 96, 3), dtype=np.uint8),
            "pose": np.array([0.05, 0.0, 0.1 - 0.01 * t, 1, 0, 0, 0, 1, 0, 0.1]),
        }
        for side, ref in refs.items():
            obs[f"tactile_{side}"] = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
            obs[f"tactile_{side}_ref"] = ref
        window.append(obs)
    return window


WINDOW = _window()


@pytest.fixture(scope="module")
def local() -> Policy:
    return Policy.load(MODEL)


@pytest.fixture(scope="module")
def expected(local: Policy) -> np.ndarray:
    """Every action the local policy predicts from now on (what the server replies)."""
    local.reset(SEED)
    return local.predict_ahead(WINDOW)


@contextmanager
def running(policy: Policy, **config) -> Iterator[PolicyServer]:
    """A server on a port the system picks, serving in a thread."""
    server = PolicyServer(policy, ServeConfig(port=0, **config))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


@pytest.fixture(scope="module")
def token_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("serve") / "token"
    path.write_text(TOKEN + "\n")
    return path


@pytest.fixture(scope="module")
def server(local: Policy, token_file: Path) -> Iterator[PolicyServer]:
    """The local policy served (one instance: each pays seconds of warm-up on its first
    chunk); every test seeds it before it compares chunks."""
    with running(local, token_file=str(token_file), max_message_mb=LIMIT_MB) as s:
        yield s


def _connect(server: PolicyServer) -> socket.socket:
    host, port = server.server_address[:2]
    return socket.create_connection((host, port), timeout=WAIT)


def _predict_frame(window: list[dict], token: str | None = TOKEN) -> bytes:
    arrays = {k: np.stack([obs[k] for obs in window]) for k in window[-1]}
    return encode({"type": "predict", "token": token}, arrays)


def _assert_serves(server: PolicyServer, expected: np.ndarray) -> None:
    """A good client gets the right chunk."""
    with RemotePolicy(server.address, token=TOKEN, timeout=WAIT) as remote:
        remote.reset(SEED)
        np.testing.assert_array_equal(remote.predict_ahead(WINDOW), expected)


def test_hello_reset_and_predict_answer_as_the_local_policy(
    server: PolicyServer, local: Policy, expected: np.ndarray
) -> None:
    with RemotePolicy(server.address, token=TOKEN, timeout=WAIT) as remote:
        for name in ("n_obs_steps", "horizon", "n_action_steps", "variant", "image_size"):
            assert getattr(remote.config, name) == getattr(local.config, name)
        assert remote.config.keys["wrist_rgb"]["shape"] == [96, 96, 3]
        assert remote.config.keys["tactile_left_ref"]["shape"] == [96, 96, 3]
        assert remote.config.keys["pose"]["shape"] == [10]
        remote.reset(SEED)
        first = remote.predict_ahead(WINDOW)
        second = remote.predict_ahead(WINDOW)  # the noise moved on, as locally
        remote.reset(SEED)
        executed = remote.predict(WINDOW)  # the chunk's first n_action_steps
    c = local.config
    assert first.shape == (c.horizon - c.n_obs_steps + 1, 10) and first.dtype == np.float64
    np.testing.assert_array_equal(first, expected)
    np.testing.assert_array_equal(executed, expected[: c.n_action_steps])
    local.reset(SEED)
    local.predict(WINDOW)
    np.testing.assert_array_equal(second, local.predict_ahead(WINDOW))
    assert not np.array_equal(first, second)


def test_deploy_runs_through_the_server_with_its_overlap_and_safety(
    server: PolicyServer, token_file: Path, capsys
) -> None:
    """`dexfruit deploy --policy-server`: the same loop on the simulated robot, with the
    chunks computed by the server (the world's 96 px cameras are what the policy needs)."""
    argv = ["deploy", "--policy-server", server.address, "--token-file", str(token_file)]
    argv += ["--episodes", "1", "--seed", "1000", "--max-ticks", "12", "--json", "--no-progress"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ticks"] == 12  # an episode this short neither places nor drops the fruit
    assert report["missed_ticks"] <= report["ticks"]
    assert all(stop["reason"] in STOP_REASONS for stop in report["safety_stops"])
    assert report["max_latency_ms"] > 0 and set(report["tick_lateness_ms"]) == {
        "median",
        "p99",
        "max",
    }


@pytest.mark.parametrize(
    "argv, complaint",
    [
        ([], "one of the arguments --checkpoint --policy-server is required"),
        (["--checkpoint", "x", "--policy-server", "h:1"], "not allowed with argument"),
    ],
)
def test_deploy_takes_a_checkpoint_or_a_server(argv: list[str], complaint: str, capsys) -> None:
    with pytest.raises(SystemExit):
        main(["deploy", *argv])
    assert complaint in capsys.readouterr().err


def _raw(fields: dict, body: bytes = b"") -> bytes:
    """A frame with any header fields (no schema added) and any body."""
    head = json.dumps(fields).encode()
    return PREFIX.pack(MAGIC, len(head), len(body)) + head + body


@pytest.mark.parametrize(
    "message, code",
    [
        # each sends only what the server reads: closing a socket with unread input resets it,
        # which could drop the reply before the test reads it
        pytest.param(b"\xffgarbage".ljust(PREFIX.size, b"!"), "malformed", id="garbage"),
        pytest.param(PREFIX.pack(MAGIC, 3, 0) + b"{{{", "malformed", id="header not JSON"),
        pytest.param(_raw({"schema": 2, "type": "hello", "token": TOKEN}), "version", id="v2"),
        pytest.param(_raw({"type": "hello", "token": TOKEN}), "version", id="no schema"),
        pytest.param(PREFIX.pack(MAGIC, 10, int(LIMIT_MB * 1e6) + 1), "too_large", id="body"),
        pytest.param(PREFIX.pack(MAGIC, 10**6, 0), "too_large", id="header"),
        pytest.param(encode({"type": "hello"}), "unauthorized", id="no token"),
        pytest.param(encode({"type": "hello", "token": "wrong"}), "unauthorized", id="wrong"),
        pytest.param(encode({"type": "hello", "token": 12345}), "unauthorized", id="number"),
        pytest.param(encode({"type": "train", "token": TOKEN}), "malformed", id="unknown type"),
    ],
)
def test_a_broken_message_is_answered_its_connection_closed_and_the_server_serves_on(
    server: PolicyServer, expected: np.ndarray, message: bytes, code: str
) -> None:
    """What breaks the stream or the trust is answered before any body is read, and the
    connection is closed (an oversized body is never read)."""
    with _connect(server) as sock:
        sock.sendall(message)
        reply, _ = receive(sock, 1 << 20)
        assert (reply["ok"], reply["error"], reply["closing"]) == (False, code, True)
        assert sock.recv(1) == b""  # closed by the server
    _assert_serves(server, expected)


def _pickled_npz() -> bytes:
    """A predict whose body smuggles a pickled object (np.savez pickles object arrays)."""
    arrays = {k: np.stack([obs[k] for obs in WINDOW]) for k in WINDOW[-1]}
    arrays["wrist_rgb"] = np.array([{"run": "code"}], dtype=object)
    return encode({"type": "predict", "token": TOKEN}, arrays)


def _without(key: str) -> list[dict]:
    return [{k: v for k, v in obs.items() if k != key} for obs in WINDOW]


def _reshaped(key: str, shape: tuple[int, ...]) -> list[dict]:
    return [{**obs, key: np.zeros(shape, dtype=obs[key].dtype)} for obs in WINDOW]


@pytest.mark.parametrize(
    "message",
    [
        pytest.param(_predict_frame(_without("wrist_rgb")), id="missing key"),
        pytest.param(_predict_frame(_without("tactile_right_ref")), id="missing reference"),
        pytest.param(_predict_frame(_reshaped("wrist_rgb", (64, 64, 3))), id="wrong image size"),
        pytest.param(_predict_frame(_reshaped("pose", (7,))), id="wrong pose size"),
        pytest.param(_predict_frame(_window(steps=3)), id="too many steps"),
        pytest.param(_pickled_npz(), id="pickled object"),
        pytest.param(
            _raw({"schema": 1, "type": "predict", "token": TOKEN}, b"not a zip"), id="not npz"
        ),
        pytest.param(encode({"type": "reset", "seed": "abc", "token": TOKEN}), id="bad seed"),
    ],
)
def test_a_bad_request_is_answered_and_the_same_connection_serves_on(
    server: PolicyServer, expected: np.ndarray, message: bytes
) -> None:
    with _connect(server) as sock:
        sock.sendall(message)
        reply, _ = receive(sock, 1 << 20)
        assert (reply["ok"], reply["error"], reply["closing"]) == (False, "bad_request", False)
        sock.sendall(encode({"type": "reset", "seed": SEED, "token": TOKEN}))
        assert receive(sock, 1 << 20)[0]["ok"]
        sock.sendall(_predict_frame(WINDOW))
        reply, arrays = receive(sock, 1 << 20)
    assert reply["ok"]
    np.testing.assert_array_equal(arrays["actions"], expected)


def test_clients_that_vanish_mid_message_or_before_the_reply_do_not_stop_the_server(
    server: PolicyServer, expected: np.ndarray
) -> None:
    whole = _predict_frame(WINDOW)
    for cut in (3, PREFIX.size + 5, len(whole) // 2, len(whole)):
        with _connect(server) as sock:
            sock.sendall(whole[:cut])
            if cut == len(whole):
                # A whole predict draws from the noise all clients share: wait until its reply
                # is on the way (peeked, never read) so it cannot land between the good
                # client's reset and predict (CI, 12-25: 60 of 150 actions differed).
                assert sock.recv(1, socket.MSG_PEEK)
        # closed without reading a reply
    _assert_serves(server, expected)


def test_a_stalled_message_times_out_and_an_idle_client_reconnects(
    local: Policy, expected: np.ndarray
) -> None:
    with running(local, read_timeout_s=0.2) as server:
        with _connect(server) as sock:
            sock.sendall(_predict_frame(WINDOW)[: PREFIX.size])  # and then nothing
            reply, _ = receive(sock, 1 << 20)
            assert (reply["error"], reply["closing"]) == ("timeout", True)
        with RemotePolicy(server.address, timeout=WAIT) as remote:
            assert remote._sock is not None
            assert remote._sock.recv(1) == b""  # the server dropped the idle connection
            remote.reset(SEED)  # over a new one
            np.testing.assert_array_equal(remote.predict_ahead(WINDOW), expected)


def test_the_client_reports_refusals_clearly(server: PolicyServer, expected: np.ndarray) -> None:
    with pytest.raises(PolicyServerError, match="unauthorized"):
        RemotePolicy(server.address, token="wrong", timeout=WAIT)
    with pytest.raises(PolicyServerError, match="unauthorized"):
        RemotePolicy(server.address, timeout=WAIT)
    with RemotePolicy(server.address, token=TOKEN, timeout=WAIT) as remote:
        with pytest.raises(PolicyServerError, match="bad_request: .*lacks keys.*wrist_rgb"):
            remote.predict(_without("wrist_rgb"))
        with pytest.raises(PolicyServerError, match="too_large"):  # refused before sending
            remote.predict(_reshaped("wrist_rgb", (1000, 1000, 3)))
        remote.reset(SEED)  # the same client goes on
        np.testing.assert_array_equal(remote.predict_ahead(WINDOW), expected)


def test_serving_beyond_loopback_without_a_token_warns() -> None:
    assert exposure_warning("127.0.0.1", None) is None
    assert exposure_warning("::1", None) is None
    assert exposure_warning("localhost", None) is None
    assert exposure_warning("0.0.0.0", TOKEN) is None
    for host in ("0.0.0.0", "192.168.1.20", "gpu-box.lab"):
        assert "WITHOUT a token" in exposure_warning(host, None)
