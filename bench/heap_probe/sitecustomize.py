"""A heap probe for ``bench/soak.py --heap-probe``: Python imports this file at start-up in every
process that has this folder on ``PYTHONPATH`` (the bench puts it there for the stack it starts,
nowhere else). In the one process whose command line holds ``ARL_HEAP_MATCH`` (a module name)
it starts a daemon thread that, after ``ARL_HEAP_WARMUP`` seconds, starts ``tracemalloc`` (so
start-up and its imports are neither slowed nor traced: what is traced is what was allocated
since and is still alive), then every ``ARL_HEAP_EVERY`` seconds appends one JSON line to
``ARL_HEAP_DIR/heap.jsonl``: the process's RSS, the bytes tracemalloc traces (Python objects
and numpy buffers; not torch's or the DDS libraries' own allocations), and the
``ARL_HEAP_TOP`` tracebacks holding the most of them. Snapshots
stay in memory and are written as JSON, never pickled. Every other process is left alone."""

import os
import sys

_MATCH = os.environ.get("ARL_HEAP_MATCH")

if _MATCH and _MATCH in sys.orig_argv:
    import json
    import threading
    import time
    import tracemalloc
    from pathlib import Path

    _PAGE = os.sysconf("SC_PAGE_SIZE")

    def _rss_mb() -> float:  # MB = 10^6 bytes, as the soak's own samples
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * _PAGE / 1e6

    def _snapshot() -> tracemalloc.Snapshot:
        return tracemalloc.take_snapshot().filter_traces([
            tracemalloc.Filter(False, tracemalloc.__file__),
            tracemalloc.Filter(False, __file__)])

    def _watch(out: Path, warmup: float, every: float, top: int, frames: int) -> None:
        time.sleep(warmup)
        tracemalloc.start(frames)
        start = time.monotonic()
        while True:
            time.sleep(every)
            snap = _snapshot()
            held = snap.statistics("traceback")
            line = {"t_s": round(time.monotonic() - start, 1), "rss_mb": round(_rss_mb(), 2),
                    "traced_mb": round(sum(s.size for s in held) / 1e6, 3),
                    "top": [{"size_kb": round(s.size / 1024, 1), "count": s.count,
                             "traceback": [f"{f.filename}:{f.lineno}"  # oldest call first
                                           for f in s.traceback]}
                            for s in held[:top]]}
            with (out / "heap.jsonl").open("a") as handle:
                handle.write(json.dumps(line) + "\n")
            del snap

    threading.Thread(target=_watch, name="arl-heap-probe", daemon=True, args=(
        Path(os.environ["ARL_HEAP_DIR"]), float(os.environ.get("ARL_HEAP_WARMUP", "300")),
        float(os.environ.get("ARL_HEAP_EVERY", "120")), int(os.environ.get("ARL_HEAP_TOP", "15")),
        int(os.environ.get("ARL_HEAP_FRAMES", "10")))).start()
