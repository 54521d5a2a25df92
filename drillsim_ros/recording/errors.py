"""Errors of the recording package (one module, used at every boundary, as rosbags does).

- ``RecordingError``: anything the recording package refuses or cannot do: a path it will not
  record to (``resolve_record_path``), a file that is not a readable ROS 2 MCAP recording, a
  recording that failed. Subclasses ValueError, like the project's other input errors
  (ConfigError, ScenarioError, DiagnosisInputError), so ``except ValueError`` at a CLI or node
  boundary turns it into a message.
- ``RecordingWriteError``: a recording whose data could not be written (disk full, file-size
  limit, I/O error). Also an ``OSError``, so callers that catch I/O errors keep working; the
  original exception is its ``__cause__``.
"""

from __future__ import annotations


class RecordingError(ValueError):
    """The recording package refused a path or file, or a recording failed (message says why)."""


class RecordingWriteError(RecordingError, OSError):
    """Writing a recording failed (disk full, file-size limit, I/O error); ``__cause__`` is the OSError."""

    def __init__(self, message: str) -> None:
        super().__init__(message)

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""
