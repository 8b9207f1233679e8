"""The OpenAI-compatible VLM client against a local chat-completions server thread, plus the VLM
grounder and view scorer built on it."""

from __future__ import annotations

import base64
import io
import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from graspview.perception.base import CandidateView, ScoringContext, TargetNotFound
from graspview.perception.vlm.base import (
    VLMConnectionError,
    VLMHTTPError,
    VLMReplyError,
    VLMSchemaError,
    VLMTimeoutError,
    parse_reply,
    schema_errors,
)
from graspview.perception.vlm.client import OpenAIChatClient
from graspview.perception.vlm.grounder import VLMGrounder, send_size
from graspview.perception.vlm.prompts import GROUNDING_SCHEMA, VIEW_SCORE_SCHEMA
from graspview.perception.vlm.scorer import VLMViewScorer

SCORE = {"visibility": 0.8, "grasp_suitability": 0.6, "occlusion": 0.1, "reason": "side view"}


def completion(content: str) -> dict:
    return {
        "id": "chatcmpl-1",
        "object": "chat.completion",
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": content},
                "finish_reason": "stop",
            }
        ],
    }


class ScriptedServer:
    """Answers each POST with the next scripted (status, body, delay_s); records the requests."""

    def __init__(self, script):
        self.script = list(script)
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                length = int(self.headers["Content-Length"])
                owner.requests.append(
                    {"path": self.path, "body": json.loads(self.rfile.read(length))}
                )
                owner.headers.append(dict(self.headers))
                status, body, delay = (
                    owner.script.pop(0) if owner.script else (500, "script exhausted", 0)
                )
                time.sleep(delay)
                data = (body if isinstance(body, str) else json.dumps(body)).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


def client(url, **kw):
    kw.setdefault("timeout_s", 5.0)
    kw.setdefault("backoff_s", 0.01)
    return OpenAIChatClient(url, "qwen2.5-vl", api_key="secret", **kw)


IMAGE = np.random.default_rng(0).integers(0, 255, size=(24, 32, 3), dtype=np.uint8)


def test_valid_reply_and_request_format():
    from PIL import Image

    with ScriptedServer([(200, completion(json.dumps(SCORE)), 0)]) as server:
        answer = client(server.url).ask_json(
            "rate it", [IMAGE], VIEW_SCORE_SCHEMA, system="be brief"
        )
    assert answer == SCORE
    req = server.requests[0]
    assert req["path"] == "/v1/chat/completions"
    assert server.headers[0]["Authorization"] == "Bearer secret"
    body = req["body"]
    assert body["model"] == "qwen2.5-vl" and body["temperature"] == 0.0
    assert body["response_format"]["json_schema"]["schema"] == VIEW_SCORE_SCHEMA
    assert body["messages"][0] == {"role": "system", "content": "be brief"}
    parts = body["messages"][1]["content"]
    assert parts[-1] == {"type": "text", "text": "rate it"}
    url = parts[0]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    np.testing.assert_array_equal(decoded, IMAGE)  # PNG is lossless


def test_fenced_json_is_accepted_but_prose_is_not():
    fenced = "Here you go:\n```json\n" + json.dumps(SCORE) + "\n```"
    with ScriptedServer(
        [(200, completion(fenced), 0), (200, completion("I think it is good."), 0)]
    ) as server:
        c = client(server.url)
        assert c.ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA) == SCORE
        with pytest.raises(VLMReplyError, match="not valid JSON") as info:
            c.ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA)
    assert "I think it is good." in info.value.raw


def test_schema_violation_raises_schema_error():
    bad = dict(SCORE, visibility=1.5)
    del bad["occlusion"]
    with ScriptedServer([(200, completion(json.dumps(bad)), 0)]) as server:
        with pytest.raises(VLMSchemaError) as info:
            client(server.url).ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA)
    message = str(info.value)
    assert "1.5 > maximum 1.0" in message and "missing required property 'occlusion'" in message


def test_body_that_is_not_a_chat_completion_raises_reply_error():
    with ScriptedServer(
        [(200, {"result": "ok"}, 0), (200, "<html>proxy error</html>", 0)]
    ) as server:
        c = client(server.url)
        with pytest.raises(VLMReplyError, match="choices"):
            c.ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA)
        with pytest.raises(VLMReplyError, match="did not answer with JSON"):
            c.ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA)


def test_server_error_is_retried_then_succeeds():
    script = [
        (500, {"error": "busy"}, 0),
        (503, {"error": "busy"}, 0),
        (200, completion(json.dumps(SCORE)), 0),
    ]
    with ScriptedServer(script) as server:
        assert client(server.url, max_retries=2).ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA) == SCORE
    assert len(server.requests) == 3


def test_persistent_server_error_and_client_error():
    with ScriptedServer(
        [(500, {"error": "down"}, 0)] * 2 + [(400, {"error": "bad image"}, 0)]
    ) as server:
        c = client(server.url, max_retries=1)
        with pytest.raises(VLMHTTPError, match="HTTP 500") as info:
            c.ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA)
        assert info.value.status == 500 and "after 2 attempts" in str(info.value)
        with pytest.raises(VLMHTTPError, match="bad image") as info:
            c.ask_json("q", [IMAGE], VIEW_SCORE_SCHEMA)  # 4xx: not retried
        assert info.value.status == 400
    assert len(server.requests) == 3


def test_timeout_raises_timeout_error():
    with ScriptedServer([(200, completion(json.dumps(SCORE)), 1.0)]) as server:
        t0 = time.perf_counter()
        with pytest.raises(VLMTimeoutError, match=r"within 0\.2 s"):
            client(server.url, timeout_s=0.2, max_retries=0).ask_json(
                "q", [IMAGE], VIEW_SCORE_SCHEMA
            )
        assert time.perf_counter() - t0 < 0.9


def test_connection_refused_raises_connection_error():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens there now
    with pytest.raises(VLMConnectionError, match="cannot reach") as info:
        client(f"http://127.0.0.1:{port}/v1", max_retries=1).ask_json(
            "q", [IMAGE], VIEW_SCORE_SCHEMA
        )
    assert not isinstance(info.value, VLMTimeoutError)


def test_bad_client_arguments():
    with pytest.raises(ValueError, match="http"):
        OpenAIChatClient("localhost:8000", "m")
    with pytest.raises(ValueError, match="model"):
        OpenAIChatClient("http://localhost:8000/v1", "")


def test_schema_checker_subset():
    assert schema_errors(True, {"type": "number"})  # a bool is not a JSON number
    assert not schema_errors(3, {"type": "number", "minimum": 0})
    assert schema_errors(
        {"a": 1, "b": 2}, {"type": "object", "properties": {"a": {}}, "additionalProperties": False}
    )
    assert schema_errors([1, 2, 3], {"type": "array", "maxItems": 2})
    with pytest.raises(VLMReplyError, match="not an object"):
        parse_reply("[1, 2]", {"type": "object"})


# ----------------------------------------------------------------------------- scorer and grounder


def _view(rgb):
    return CandidateView(
        T_base_cam=np.eye(4),
        rgb=rgb,
        depth=np.zeros(rgb.shape[:2], np.float32),
        target_mask=np.zeros(rgb.shape[:2], bool),
    )


def _context(query="the red bottle"):
    return ScoringContext(
        query=query,
        K=np.eye(3),
        hw=(24, 32),
        points_base=np.zeros((0, 3)),
        colors=np.zeros((0, 3), np.uint8),
        target_index=np.zeros(0, bool),
        center_base=np.zeros(3),
        observed_T_base_cam=np.eye(4)[None],
    )


def test_vlm_scorer_over_http():
    second = {"visibility": 0.2, "grasp_suitability": 0.3, "occlusion": 0.9, "reason": "hidden"}
    script = [(200, completion(json.dumps(SCORE)), 0), (200, completion(json.dumps(second)), 0)]
    with ScriptedServer(script) as server:
        scores = VLMViewScorer(client(server.url)).score(
            [_view(IMAGE), _view(IMAGE[::-1].copy())], _context()
        )
    assert [(s.s_vis, s.s_grasp, s.s_occl) for s in scores] == [(0.8, 0.6, 0.1), (0.2, 0.3, 0.9)]
    assert scores[1].note == "hidden"
    prompt = server.requests[0]["body"]["messages"][1]["content"][-1]["text"]
    assert '"the red bottle"' in prompt and "visibility" in prompt and "occlusion" in prompt


def test_vlm_scorer_rejects_out_of_range_scores():
    with ScriptedServer([(200, completion(json.dumps(dict(SCORE, occlusion=-0.2))), 0)]) as server:
        with pytest.raises(VLMSchemaError):
            VLMViewScorer(client(server.url)).score([_view(IMAGE)], _context())


def test_vlm_grounder_maps_sent_pixels_back_to_the_image():
    image = np.zeros((480, 640, 3), np.uint8)
    assert send_size((480, 640), 1008) == (476, 616)
    sh, sw = send_size((480, 640), 336)
    assert (sh, sw) == (252, 336)
    answer = {
        "found": True,
        "box": [84, 63, 168, 126],
        "points": [[126, 94.5], [400, 10]],
        "confidence": 0.8,
    }
    with ScriptedServer([(200, completion(json.dumps(answer)), 0)]) as server:
        prompts = VLMGrounder(client(server.url), send_max_side=336).ground(image, "red bottle")
    np.testing.assert_allclose(prompts.boxes, [[160, 120, 320, 240]], rtol=1e-9)
    np.testing.assert_allclose(
        prompts.points, [[240, 180]]
    )  # the point outside the image is dropped
    assert (
        prompts.point_labels.tolist() == [1]
        and prompts.scores.tolist() == [0.8]
        and prompts.source == "vlm"
    )
    sent = server.requests[0]["body"]["messages"][1]["content"]
    assert "336 pixels wide and 252 pixels high" in sent[-1]["text"]
    assert (
        server.requests[0]["body"]["response_format"]["json_schema"]["schema"] == GROUNDING_SCHEMA
    )


def test_vlm_grounder_not_found_and_bad_box():
    image = np.zeros((48, 64, 3), np.uint8)
    missing = {"found": False, "box": [0, 0, 0, 0], "points": [], "confidence": 0.9}
    outside = {"found": True, "box": [500, 500, 600, 600], "points": [], "confidence": 0.9}
    script = [(200, completion(json.dumps(missing)), 0), (200, completion(json.dumps(outside)), 0)]
    with ScriptedServer(script) as server:
        grounder = VLMGrounder(client(server.url))
        with pytest.raises(TargetNotFound) as info:
            grounder.ground(image, "blue mug")
        assert info.value.query == "blue mug"
        with pytest.raises(VLMReplyError, match="outside"):
            grounder.ground(image, "blue mug")


def test_registry_builds_vlm_backends_without_torch():
    from graspview import registry

    vlm = registry.build("vlm", "openai", base_url="http://127.0.0.1:9/v1", model="m")
    assert isinstance(vlm, OpenAIChatClient)
    scorer = registry.build("scorer", "vlm", vlm=vlm)
    grounder = registry.build(
        "grounding", "vlm", vlm_backend="openai", base_url="http://127.0.0.1:9/v1", model="m"
    )
    assert scorer.name == "vlm" and grounder.name == "vlm"
