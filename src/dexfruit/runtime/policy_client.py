"""`RemotePolicy`: a `Policy` served by `dexfruit serve` on another machine, with the surface
`deploy` uses (``config``, ``reset(seed)``, ``predict_ahead(window)``, ``predict(window)``), so
the loop runs with either.

Needs neither torch nor a GPU: only numpy and the standard library, as on a robot PC.
"""

from __future__ import annotations

import dataclasses
import socket
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dexfruit.runtime.server import PolicySummary, ProtocolError, encode, receive

REPLY_LIMIT = 16 * 1024 * 1024
"""Largest reply the client reads (an action chunk is a few kB)."""


class PolicyServerError(ValueError):
    """The server refused a request or its policy failed; ``code`` is one of
    `dexfruit.runtime.server.ERRORS`. A ValueError, as a local `Policy`'s refusal of an
    observation is, so the command line prints its message."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"policy server: {code}: {message}")
        self.code = code


def parse_address(address: str | tuple[str, int]) -> tuple[str, int]:
    """``"HOST:PORT"`` (or ``"[v6]:PORT"``, or a tuple) -> (host, port)."""
    if isinstance(address, tuple):
        return address
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"policy server address must be HOST:PORT, got {address!r}")
    return host.strip("[]") or "127.0.0.1", int(port)


class RemotePolicy:
    """A policy behind `dexfruit serve` at ``address`` (``HOST:PORT``).

    ``token``: the server's shared token (`dexfruit.runtime.server.read_token` reads a
    token file). ``timeout``: seconds to wait for a connection or a reply before raising
    `TimeoutError` (a paper-size chunk takes ~0.1 s on a GPU). The connection is opened
    here (asking ``hello`` for the policy's config) and opened again when the server has
    closed an idle one. Server refusals raise `PolicyServerError`.
    """

    def __init__(
        self, address: str | tuple[str, int], token: str | None = None, timeout: float = 30.0
    ) -> None:
        self.host, self.port = parse_address(address)
        self.token, self.timeout = token, timeout
        self._sock: socket.socket | None = None
        self._limit: int | None = None  # the server's, known from hello on
        self._lock = threading.Lock()  # deploy predicts from a worker thread
        reply, _ = self._request({"type": "hello"})
        summary = reply.get("policy", {})
        names = [f.name for f in dataclasses.fields(PolicySummary)]
        if not isinstance(summary, dict) or set(names) - set(summary):
            raise PolicyServerError("malformed", f"hello reply without a policy summary: {reply}")
        self.config = PolicySummary(**{name: summary[name] for name in names})
        self._limit = self.config.max_message_bytes

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def reset(self, seed: int | None = None) -> None:
        """Reseed the served policy's sampling noise (`Policy.reset`)."""
        self._request({"type": "reset", "seed": seed})

    def predict(self, obs_history: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray:
        """Actions to execute now, (n_action_steps, 10) float64, as `Policy.predict`."""
        return self.predict_ahead(obs_history)[: self.config.n_action_steps]

    def predict_ahead(self, obs_history: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray:
        """Every predicted action from now on, (horizon - n_obs_steps + 1, 10) float64, as
        `Policy.predict_ahead`."""
        window = list(obs_history)[-self.config.n_obs_steps :]
        arrays = {
            key: np.stack([np.asarray(obs[key]) for obs in window])
            for key in self.config.keys
            if key in window[-1]
        }
        _, out = self._request({"type": "predict"}, arrays)
        actions = out.get("actions")
        ahead = self.config.horizon - self.config.n_obs_steps + 1
        shape = (ahead, self.config.action_dim)
        if actions is None or actions.shape != shape:
            got = None if actions is None else actions.shape
            raise PolicyServerError("malformed", f"predict reply holds actions {got}, not {shape}")
        return actions

    def close(self) -> None:
        """Close the connection (the next request opens a new one)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> RemotePolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _request(
        self, header: dict[str, Any], arrays: Mapping[str, np.ndarray] | None = None
    ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Send one request, return the reply's (header, arrays); reconnect once when a
        connection opened earlier turns out closed (the server drops idle ones)."""
        message = encode({**header, "token": self.token}, arrays)
        if self._limit is not None and len(message) > self._limit:
            raise PolicyServerError(
                "too_large", f"request of {len(message)} bytes, the server takes {self._limit}"
            )
        with self._lock:
            while True:
                fresh = self._sock is None
                if fresh:
                    self._sock = socket.create_connection((self.host, self.port), self.timeout)
                try:
                    self._sock.sendall(message)
                    reply, out = receive(self._sock, REPLY_LIMIT)
                    break
                except ProtocolError as err:
                    self.close()
                    raise PolicyServerError(err.code, f"unreadable reply: {err}") from err
                except TimeoutError as err:
                    self.close()  # a late reply would answer the next request
                    raise TimeoutError(
                        f"policy server {self.address}: no reply within {self.timeout} s"
                    ) from err
                except OSError as err:
                    self.close()
                    if fresh:
                        raise ConnectionError(f"policy server {self.address}: {err}") from err
        if not reply.get("ok"):
            if reply.get("closing"):
                self.close()
            raise PolicyServerError(str(reply.get("error")), str(reply.get("message")))
        return reply, out
