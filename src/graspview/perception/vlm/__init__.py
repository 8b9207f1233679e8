"""Vision-language model backends (HTTP chat-completions client, local transformers model), the
prompts of the paper's VLM stages, and the VLM grounder and view scorer built on them."""

from graspview.perception.vlm.base import (
    VLM,
    VLMConnectionError,
    VLMError,
    VLMHTTPError,
    VLMReplyError,
    VLMSchemaError,
    VLMTimeoutError,
)

__all__ = [
    "VLM",
    "VLMConnectionError",
    "VLMError",
    "VLMHTTPError",
    "VLMReplyError",
    "VLMSchemaError",
    "VLMTimeoutError",
]
