"""``openai`` VLM backend: an OpenAI-compatible chat-completions client (stdlib ``urllib`` only).

Works with any server speaking ``POST {base_url}/chat/completions``: vLLM (``vllm serve
Qwen/Qwen2.5-VL-7B-Instruct``), Ollama (``http://localhost:11434/v1``), llama.cpp's server and
hosted APIs. Images travel as base64 PNG data URLs in ``image_url`` content parts. The answer must
be a JSON object satisfying a schema; ``response_format="json_schema"`` asks the server to enforce
it (vLLM and Ollama do), ``"json_object"`` asks only for JSON, ``None`` sends no hint for servers
that reject the field (a strict hosted mode may refuse range keywords such as
``minimum`` / ``maxItems`` at times: use ``"json_object"`` there). Whatever the server promises,
the reply is parsed and validated here.

Retries (with exponential back-off) cover connection failures, timeouts, HTTP 429 and 5xx; other
4xx statuses and malformed replies fail at once with a typed error.
"""

from __future__ import annotations

import base64
import io
import json
import os
import socket
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.perception.base import check_image
from graspview.perception.vlm.base import (
    VLMConnectionError,
    VLMError,
    VLMHTTPError,
    VLMReplyError,
    VLMTimeoutError,
    parse_reply,
)

_RETRY_STATUSES = {408, 429, 500, 502, 503, 504}


def encode_png_data_url(image: NDArray[np.uint8]) -> str:
    """A ``data:image/png;base64,...`` URL of an (H, W, 3) uint8 image."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(check_image(image)).save(buffer, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def user_message(prompt: str, images: Sequence[NDArray[np.uint8]]) -> dict[str, Any]:
    """One user turn: the images, then the text (the order Qwen-VL and LLaVA were tuned on)."""
    parts: list[dict[str, Any]] = [
        {"type": "image_url", "image_url": {"url": encode_png_data_url(im)}} for im in images
    ]
    parts.append({"type": "text", "text": prompt})
    return {"role": "user", "content": parts}


class OpenAIChatClient:
    """VLM over an OpenAI-compatible server.

    base_url: e.g. ``http://localhost:8000/v1``; model: the served model's name; api_key: sent as
    a bearer token (defaults to ``$OPENAI_API_KEY`` if set, else none); timeout_s: per request;
    max_retries: extra attempts after the first; backoff_s: first back-off, doubled each retry.
    """

    name = "openai"

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 60.0,
        max_retries: int = 2,
        backoff_s: float = 0.5,
        temperature: float = 0.0,
        max_tokens: int = 512,
        response_format: str | None = "json_schema",
    ) -> None:
        if not base_url or not base_url.startswith(("http://", "https://")):
            raise ValueError(
                "base_url must be an http(s) URL such as http://localhost:8000/v1, "
                f"got {base_url!r}"
            )
        if not model:
            raise ValueError("model must name the served model")
        if timeout_s <= 0 or max_retries < 0 or backoff_s < 0:
            raise ValueError("timeout_s must be > 0, max_retries and backoff_s >= 0")
        if response_format not in ("json_schema", "json_object", None):
            raise ValueError(
                "response_format must be 'json_schema', 'json_object' or None, "
                f"got {response_format!r}"
            )
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.api_key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY")
        self.timeout_s = float(timeout_s)
        self.max_retries = int(max_retries)
        self.backoff_s = float(backoff_s)
        self.temperature = float(temperature)
        self.max_tokens = int(max_tokens)
        self.response_format = response_format

    @property
    def endpoint(self) -> str:
        return self.base_url + "/chat/completions"

    def _post_once(self, body: bytes) -> dict[str, Any]:
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        request = urllib.request.Request(self.endpoint, data=body, headers=headers, method="POST")
        with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
            raw = response.read().decode("utf-8", errors="replace")
        try:
            payload = json.loads(raw)
        except json.JSONDecodeError:
            raise VLMReplyError(f"{self.endpoint} did not answer with JSON", raw) from None
        if not isinstance(payload, dict):
            raise VLMReplyError(f"{self.endpoint} answered JSON that is not an object", raw)
        return payload

    def _post(self, payload: dict[str, Any]) -> dict[str, Any]:
        """POST with retries; typed errors for every way it can fail."""
        body = json.dumps(payload).encode("utf-8")
        attempts = self.max_retries + 1
        last: VLMError | None = None
        for attempt in range(attempts):
            if attempt:
                time.sleep(self.backoff_s * 2 ** (attempt - 1))
            try:
                return self._post_once(body)
            except urllib.error.HTTPError as exc:
                detail = exc.read().decode("utf-8", errors="replace")[:300]
                last = VLMHTTPError(exc.code, f"{self.endpoint} answered HTTP {exc.code}: {detail}")
                if exc.code not in _RETRY_STATUSES:
                    raise last from None
            except urllib.error.URLError as exc:
                if isinstance(exc.reason, (TimeoutError, socket.timeout)):
                    last = VLMTimeoutError(
                        f"{self.endpoint} did not answer within {self.timeout_s:g} s"
                    )
                else:
                    last = VLMConnectionError(f"cannot reach {self.endpoint}: {exc.reason}")
            except TimeoutError:
                last = VLMTimeoutError(
                    f"{self.endpoint} did not answer within {self.timeout_s:g} s"
                )
            except (ConnectionError, OSError) as exc:
                last = VLMConnectionError(f"connection to {self.endpoint} failed: {exc}")
        if last is None:  # unreachable: the loop runs at least once and every failure sets it
            last = VLMConnectionError(f"no attempt reached {self.endpoint}")
        last.args = (f"{last} (after {attempts} attempt{'s' if attempts > 1 else ''})",)
        raise last

    def chat(self, messages: list[dict[str, Any]], schema: dict[str, Any] | None = None) -> str:
        """Send ``messages``; return the first choice's text content."""
        payload: dict[str, Any] = {
            "model": self.model,
            "messages": messages,
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }
        if schema is not None and self.response_format == "json_schema":
            payload["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "answer", "schema": schema, "strict": True},
            }
        elif schema is not None and self.response_format == "json_object":
            payload["response_format"] = {"type": "json_object"}
        reply = self._post(payload)
        try:
            content = reply["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise VLMReplyError(
                "reply has no choices[0].message.content", json.dumps(reply)[:300]
            ) from None
        if isinstance(content, list):  # some servers return content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        if not isinstance(content, str):
            raise VLMReplyError(f"message content is {type(content).__name__}, not text")
        return content

    def ask_json(
        self,
        prompt: str,
        images: Sequence[NDArray[np.uint8]],
        schema: dict[str, Any],
        *,
        system: str | None = None,
    ) -> dict[str, Any]:
        """Ask about ``images``; the reply's JSON object validated against ``schema``."""
        messages: list[dict[str, Any]] = []
        if system:
            messages.append({"role": "system", "content": system})
        messages.append(user_message(prompt, images))
        return parse_reply(self.chat(messages, schema), schema)


def create(
    base_url: str = "http://localhost:8000/v1",
    model: str = "",
    api_key: str | None = None,
    timeout_s: float = 60.0,
    max_retries: int = 2,
    response_format: str | None = "json_schema",
) -> OpenAIChatClient:
    """Registry factory. ``model`` is required: the name the server serves."""
    return OpenAIChatClient(
        base_url,
        model,
        api_key=api_key,
        timeout_s=timeout_s,
        max_retries=max_retries,
        response_format=response_format,
    )
