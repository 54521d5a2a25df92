"""MCAP recording in the layout ``ros2 bag record -s mcap`` (Jazzy) writes; reading and recovery.

```python
rec = McapRecorder("run.mcap", flush_interval_s=1.0)      # writes run.mcap.part until close()
rec.add_topic("/bit/speed", "std_msgs/msg/Float64", qos)
rec.write("/bit/speed", msg, log_time_ns=sim_time_ns)      # thread-safe, no I/O in the caller
rec.close()
for topic, msg_type, log_time_ns, msg in read_messages("run.mcap"): ...
recover("run.mcap.part", "run.mcap")                       # after a crash (SIGKILL, power loss)
```
See docs/recording.md.
"""

from .reader import (
    ChannelInfo,
    RawMessage,
    RecordingError,
    RecoveryReport,
    channels,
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
    "RecoveryReport",
    "channels",
    "full_definition",
    "read_messages",
    "read_raw",
    "recover",
    "scan",
    "type_hash",
]
