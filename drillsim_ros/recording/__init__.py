"""MCAP recording in the layout ``ros2 bag record -s mcap`` (Jazzy) writes; reading and recovery.

```python
path = resolve_record_path("runs/", overwrite=False)      # -> runs/drillsim_<UTC>.mcap, or RecordingError
rec = McapRecorder(path, flush_interval_s=1.0)            # writes <path>.part until close()
rec.add_topic("/bit/speed", "std_msgs/msg/Float64", qos)
rec.write("/bit/speed", msg, log_time_ns=sim_time_ns)      # thread-safe, no I/O in the caller
if rec.error: ...                                          # set at once when writing fails
rec.close()                                                # raises RecordingError if anything failed
for topic, msg_type, log_time_ns, msg in read_messages("run.mcap"): ...
report = recover("run.mcap.part", "run.mcap")              # after a crash or damage
```
See docs/recording.md.
"""

from .errors import RecordingError, RecordingWriteError
from .paths import resolve_record_path
from .reader import (
    ChannelInfo,
    RawMessage,
    RecoveryReport,
    ScanResult,
    channels,
    is_complete,
    read_messages,
    read_raw,
    recover,
    scan,
)
from .schemas import full_definition, type_hash
from .writer import McapRecorder, RecorderStats

__all__ = [
    "ChannelInfo",
    "McapRecorder",
    "RawMessage",
    "RecorderStats",
    "RecordingError",
    "RecordingWriteError",
    "RecoveryReport",
    "ScanResult",
    "channels",
    "full_definition",
    "is_complete",
    "read_messages",
    "read_raw",
    "recover",
    "resolve_record_path",
    "scan",
    "type_hash",
]
