"""What every VLM backend offers, its typed errors, and JSON reply parsing + schema checks.

A VLM here answers one question about some images with a JSON object that must satisfy a JSON
schema. Backends: :mod:`.client` (any OpenAI-compatible chat-completions server: vLLM, Ollama,
llama.cpp, hosted APIs) and :mod:`.transformers_vlm` (a local Qwen2.5-VL-class model).

The schema checker implements the subset of JSON Schema the prompts use (``type``,
``properties``, ``required``, ``additionalProperties: false``, ``items``, ``minItems``,
``maxItems``, ``minimum``, ``maximum``, ``enum``); ``jsonschema`` is not a dependency.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError


class VLMError(GraspViewError):
    """Base class of VLM failures."""


class VLMConnectionError(VLMError):
    """The server could not be reached (refused, DNS, reset) after the allowed retries."""


class VLMTimeoutError(VLMConnectionError):
    """The server did not answer within the timeout, after the allowed retries."""


class VLMHTTPError(VLMError):
    """The server answered with an HTTP error status."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


class VLMReplyError(VLMError):
    """The reply is not what was asked for: not chat-completions JSON, or content not valid JSON."""

    def __init__(self, message: str, raw: str = "") -> None:
        super().__init__(message + (f"; reply began: {raw[:200]!r}" if raw else ""))
        self.raw = raw


class VLMSchemaError(VLMReplyError):
    """The reply is valid JSON but violates the requested schema."""


@runtime_checkable
class VLM(Protocol):
    name: str

    def ask_json(
        self,
        prompt: str,
        images: Sequence[NDArray[np.uint8]],
        schema: dict[str, Any],
        *,
        system: str | None = None,
    ) -> dict[str, Any]:
        """Ask about ``images``; return the reply's JSON object, validated against ``schema``."""
        ...


_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL)


def parse_json_object(text: str) -> dict[str, Any]:
    """The JSON object in a model reply: the whole text, a fenced block, or the outermost braces.

    Chat models often wrap JSON in markdown fences or a sentence; those wrappers are removed, but
    nothing else is repaired. Raises VLMReplyError when no JSON object can be read.
    """
    if not isinstance(text, str) or not text.strip():
        raise VLMReplyError("the VLM returned an empty reply")
    candidates = [text.strip()]
    candidates += [m.strip() for m in _FENCE.findall(text)]
    first, last = text.find("{"), text.rfind("}")
    if 0 <= first < last:
        candidates.append(text[first : last + 1])
    for candidate in candidates:
        try:
            value = json.loads(candidate)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
        raise VLMReplyError(
            f"the VLM reply is JSON but not an object (got {type(value).__name__})", text
        )
    raise VLMReplyError("the VLM reply is not valid JSON", text)


_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "string": (str,),
    "boolean": (bool,),
    "number": (int, float),
    "integer": (int,),
    "null": (type(None),),
}


def schema_errors(value: Any, schema: dict[str, Any], path: str = "$") -> list[str]:
    """Every violation of ``schema`` by ``value``, as readable strings (empty when valid)."""
    errors: list[str] = []
    expected = schema.get("type")
    if expected is not None:
        names = expected if isinstance(expected, list) else [expected]
        ok = False
        for name in names:
            types = _TYPES[name]
            # bool is an int in Python but not a number in JSON.
            if isinstance(value, types) and not (
                name in ("number", "integer") and isinstance(value, bool)
            ):
                ok = True
        if not ok:
            return [f"{path}: expected {expected}, got {type(value).__name__} {value!r}"[:300]]
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{path}: {value!r} is not one of {schema['enum']}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value != value or value in (float("inf"), float("-inf")):
            errors.append(f"{path}: {value} is not a finite number")
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{path}: {value} < minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{path}: {value} > maximum {schema['maximum']}")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            if key not in value:
                errors.append(f"{path}: missing required property {key!r}")
        if schema.get("additionalProperties") is False:
            for key in value:
                if key not in props:
                    errors.append(f"{path}: unexpected property {key!r}")
        for key, sub in props.items():
            if key in value:
                errors += schema_errors(value[key], sub, f"{path}.{key}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            errors.append(f"{path}: {len(value)} items < minItems {schema['minItems']}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{path}: {len(value)} items > maxItems {schema['maxItems']}")
        if "items" in schema:
            for i, item in enumerate(value):
                errors += schema_errors(item, schema["items"], f"{path}[{i}]")
    return errors


def parse_reply(text: str, schema: dict[str, Any]) -> dict[str, Any]:
    """Parse a reply to a JSON object and validate it; VLMReplyError / VLMSchemaError otherwise."""
    value = parse_json_object(text)
    errors = schema_errors(value, schema)
    if errors:
        raise VLMSchemaError("the VLM reply violates the schema: " + "; ".join(errors[:5]), text)
    return value
