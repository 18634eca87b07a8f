"""recorder: every graph topic, as received (CDR bytes, no decoding), into an MCAP bag.

Writes `<directory>/<name>_<YYYYmmdd_HHMMSS>.mcap` (or `path` if given) through
`bag.BagWriter`: log time = received, publish time = sent. Subscribes with the QoS each topic
is published with (best-effort streams, a deep queue so that nothing is overwritten before
it is written; /task/phase transient-local), and writes in batches (`batch_period`, 10 ms:
one wake-up a batch, not one a message). SIGINT/SIGTERM finalise the file; after a
SIGKILL the complete chunks remain readable. Counts per topic are printed at exit.

    recorder --ros-args -p name:=run1 -p directory:=bags
"""

from __future__ import annotations

import time
from pathlib import Path

from .. import messages as m
from ..bag import BagWriter, message_class
from ..bag.writer import DEFAULT_CHUNK_SIZE
from ..paths import bags_dir
from .common import (
    LATCHED_QOS,
    RECORD_STREAM_QOS,
    GraphNode,
    bag_qos,
    declare_params,
    quiet_logger,
    spin,
    topic_qos,
)

BATCH_PERIOD = 0.01  # s: well within the 1000-deep queues (1 s of a 1 kHz topic)


def bag_path(directory: str | Path, name: str) -> Path:
    return Path(directory) / f"{name}_{time.strftime('%Y%m%d_%H%M%S')}.mcap"


class Recorder(GraphNode):
    def __init__(self) -> None:
        super().__init__("recorder")
        p = declare_params(self, {"name": "graph", "directory": str(bags_dir()), "path": "",
                                  "topics": list(m.TOPIC_TYPES),
                                  "chunk_size": DEFAULT_CHUNK_SIZE,
                                  "batch_period": BATCH_PERIOD})
        period = p["batch_period"]
        if isinstance(period, bool) or not isinstance(period, int | float) \
                or not 0 <= period <= 0.5:
            raise ValueError(f"recorder: batch_period: must be 0 to 0.5 s, got {period!r}")
        # Woken at most once a batch_period (spin() sleeps the rest): the messages wait in
        # the deep queues and are written together. One wake-up per message, at ~9 messages
        # a tick, cost more CPU than the writing and slowed the whole graph on two cores.
        self.spin_period = float(period)
        unknown = [t for t in p["topics"] if t not in m.TOPIC_TYPES]
        if unknown:
            raise ValueError(f"recorder: topics: not graph topics: {unknown} "
                             f"(known: {list(m.TOPIC_TYPES)})")
        self.path = Path(p["path"]) if p["path"] else bag_path(p["directory"], p["name"])
        self.writer = BagWriter(self.path, chunk_size=int(p["chunk_size"]))
        self.subs = []
        for topic in p["topics"]:
            type_name = m.TOPIC_TYPES[topic]
            self.writer.add_topic(topic, type_name, bag_qos(topic_qos(topic)))
            qos = LATCHED_QOS if topic == m.TASK_PHASE else RECORD_STREAM_QOS
            self.subs.append(self.create_subscription(
                message_class(type_name), topic, self._writer_for(topic), qos, raw=True))
        self.get_logger().info(f"recording {len(self.subs)} topics to {self.path}")

    def _writer_for(self, topic: str):
        write = self.writer.write_serialized

        def on_message(data: bytes, info) -> None:
            write(topic, data, info["received_timestamp"], info["source_timestamp"])

        return on_message

    def on_shutdown(self) -> None:
        self.writer.close()
        counts = ", ".join(f"{t} {i.message_count}" for t, i in self.writer.topics.items())
        quiet_logger(self).info(f"{self.path}: {self.writer.message_count} messages ({counts})")
        print(f"bag: {self.path}", flush=True)


def main(argv: list[str] | None = None) -> int:
    return spin(Recorder, argv)


if __name__ == "__main__":
    raise SystemExit(main())
