"""Episode recording and offline replay (format: docs/recording-format.md).

Record: :func:`record_episode` (or :class:`EpisodeRecorder` with ``wrap_robot`` + ``attach``)
around one ``GraspView.run``. Replay: :func:`replay_episode` (``replay``) / ``graspview replay
DIR`` (:mod:`graspview.commands.replay`), on a :class:`ReplayRobot` (``replay_robot``), optionally
with the ``recorded`` backends (``recorded_backends``); :func:`compare_to_recording` and
:func:`summary_text` (``compare``) say what changed.
Only light modules are imported here; the replay imports the pipeline when it runs.
"""

from graspview.recording.compare import compare_to_recording, summary_text
from graspview.recording.format import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    Recording,
    RecordingError,
    RecordingSchemaError,
)
from graspview.recording.recorder import (
    EpisodeRecorder,
    RecordingRobot,
    RecordingSummary,
    record_episode,
)
from graspview.recording.replay import ReplayOutcome, replay_episode
from graspview.recording.replay_robot import Divergence, ReplayMissingError, ReplayRobot

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "Divergence",
    "EpisodeRecorder",
    "Recording",
    "RecordingError",
    "RecordingRobot",
    "RecordingSchemaError",
    "RecordingSummary",
    "ReplayMissingError",
    "ReplayOutcome",
    "ReplayRobot",
    "compare_to_recording",
    "record_episode",
    "replay_episode",
    "summary_text",
]
