"""recorder: every graph topic, as received (CDR bytes, no decoding), into an MCAP bag.

Writes `<directory>/<name>_<YYYYmmdd_HHMMSS>.mcap` (`_1`, `_2`, ... if taken) or `path` if
given, through `bag.BagWriter`: log time = received, publish time = sent. Subscribes with
the QoS each topic is published with (best-effort streams, a deep queue so that nothing is
overwritten before it is written; /task/phase transient-local), and writes in batches
(`batch_period`, 10 ms: one wake-up a batch, not one a message). SIGINT/SIGTERM finalise
the file; after a SIGKILL the complete chunks remain readable. Counts per topic are printed
at exit.

Never overwrites, never writes outside its folder: an existing `path` is refused, `name`
must be a plain file name (no `/`, `\\`, leading `.`, control characters; refused, not
rewritten), a `directory` that is a file is refused; each with one line on stderr and exit
code 2, before anything is subscribed.

A failed write (disk full, I/O error) ends the recording, not the graph: the bag keeps every
complete chunk and is finished if the disk allows (see `BagWriter`), one error line says so,
and the node exits by itself with EXIT_WRITE_FAILED (3). It never signals or waits for the
control nodes. (Composed in one process with them, it stops recording and the others run on;
the process then exits 3 at the end.)

    recorder --ros-args -p name:=run1 -p directory:=bags
"""

from __future__ import annotations

import rclpy

from .. import messages as m
from ..bag import BagError, BagWriter, check_bag_dir, check_bag_name, message_class
from ..bag.writer import DEFAULT_CHUNK_SIZE
from ..paths import bags_dir
from ..process_status import EXIT_WRITE_FAILED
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
from .graph_guard import GraphGuard

BATCH_PERIOD = 0.01  # s: well within the 1000-deep queues (1 s of a 1 kHz topic)


class Recorder(GraphNode):
    def __init__(self) -> None:
        super().__init__("recorder")
        p = declare_params(self, {"name": "graph", "directory": str(bags_dir()), "path": "",
                                  "topics": list(m.TOPIC_TYPES),
                                  "chunk_size": DEFAULT_CHUNK_SIZE,
                                  "batch_period": BATCH_PERIOD})
        self.guard = GraphGuard(self)  # one recorder of this name in the domain
        self.guard.require()  # before the bag file and any endpoint exist
        period = p["batch_period"]
        if isinstance(period, bool) or not isinstance(period, int | float) \
                or not 0 <= period <= 0.5:
            raise ValueError(f"recorder: batch_period: must be 0 to 0.5 s, got {period!r}")
        chunk = p["chunk_size"]
        if isinstance(chunk, bool) or not isinstance(chunk, int) or not 0 < chunk <= 1 << 28:
            raise ValueError(f"recorder: chunk_size: must be 1 to {1 << 28} bytes, got {chunk!r}")
        # Woken at most once a batch_period (spin() sleeps the rest): the messages wait in
        # the deep queues and are written together. One wake-up per message, at ~9 messages
        # a tick, cost more CPU than the writing and slowed the whole graph on two cores.
        self.spin_period = float(period)
        if not isinstance(p["topics"], list) or not all(isinstance(t, str) for t in p["topics"]):
            raise ValueError(f"recorder: topics: a list of topic names, got {p['topics']!r}")
        unknown = [t for t in p["topics"] if t not in m.TOPIC_TYPES]
        if unknown:
            raise ValueError(f"recorder: topics: not graph topics: {unknown} "
                             f"(known: {list(m.TOPIC_TYPES)})")
        for key in ("name", "directory", "path"):
            if not isinstance(p[key], str):
                raise ValueError(f"recorder: {key}: a string, got {p[key]!r}")
        self.exit_code = 0
        self.failure: str | None = None
        what = "path"
        try:
            if p["path"]:
                self.writer = BagWriter(p["path"], chunk_size=chunk)
            else:
                what = "name"
                check_bag_name(p["name"])
                what = "directory"
                check_bag_dir(p["directory"])
                what = "bag"
                self.writer = BagWriter.new_in(p["directory"], p["name"], chunk_size=chunk)
            what = "bag"
            for topic in p["topics"]:
                self.writer.add_topic(topic, m.TOPIC_TYPES[topic], bag_qos(topic_qos(topic)))
        except BagError as exc:
            raise BagError(f"recorder: {what}: {exc}") from None
        self.path = self.writer.path
        self.subs = []
        for topic in p["topics"]:
            qos = LATCHED_QOS if topic == m.TASK_PHASE else RECORD_STREAM_QOS
            self.subs.append(self.create_subscription(
                message_class(m.TOPIC_TYPES[topic]), topic, self._writer_for(topic), qos,
                raw=True))
        self.guard.start()
        self.get_logger().info(f"recording {len(self.subs)} topics to {self.path}")

    def _writer_for(self, topic: str):
        write = self.writer.write_serialized

        def on_message(data: bytes, info) -> None:
            if self.failure is not None:
                return  # the recording has ended; the queue drains into nothing
            try:
                write(topic, data, info["received_timestamp"], info["source_timestamp"])
            except BagError as exc:
                self._stop(exc)

        return on_message

    def _stop(self, exc: BagError) -> None:
        """A write failed: the writer has already kept and finished what it could. Say so
        once, and end this node's process (not the graph's)."""
        self.failure = str(exc)
        self.exit_code = EXIT_WRITE_FAILED
        self.get_logger().error(f"recording ended: {exc}")
        executor = self.executor
        alone = executor is None or list(executor.get_nodes()) == [self]
        if alone:
            rclpy.try_shutdown(context=self.context)

    def on_shutdown(self) -> None:
        if not self.writer.closed:
            try:
                self.writer.close()
            except BagError as exc:  # the disk filled up while finishing
                self.failure = str(exc)
                self.exit_code = EXIT_WRITE_FAILED
                quiet_logger(self).error(f"recording ended: {exc}")
        counts = ", ".join(f"{t} {i.message_count}" for t, i in self.writer.topics.items())
        state = "finished" if self.writer.finished else "not finished"
        quiet_logger(self).info(f"{self.path}: {self.writer.message_count} messages ({counts})"
                                + ("" if self.failure is None else f"; {state}, "
                                   f"{self.writer.lost_count} lost to the write error"))
        print(f"bag: {self.path}", flush=True)


def main(argv: list[str] | None = None) -> int:
    return spin(Recorder, argv)


if __name__ == "__main__":
    raise SystemExit(main())
