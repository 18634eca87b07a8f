"""The process around a 1 kHz loop (layer 2, beside model): the garbage collector, SCHED_FIFO
and CPU affinity (`realtime`), and which DDS transport a process uses (`dds`). ROS-free; may
import `core` only."""
