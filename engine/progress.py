"""A plain stderr progress bar that appears only once a job has run for a couple of seconds."""
import sys
import time


class Progress:
    def __init__(self, total, label="", *, delay_s=2.0, stream=None, width=30):
        self.total, self.label, self.delay_s = total, label, delay_s
        self.stream = stream or sys.stderr
        self.width = width
        self.start = time.perf_counter()
        self.shown = False

    def update(self, done):
        elapsed = time.perf_counter() - self.start
        if elapsed < self.delay_s and done < self.total:
            return
        if not self.shown and done >= self.total and elapsed < self.delay_s:
            return
        self.shown = True
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(frac * self.width)
        eta = elapsed / frac - elapsed if frac > 0 else float("inf")
        self.stream.write(f"\r{self.label} [{bar:<{self.width}}] {done}/{self.total} "
                          f"{elapsed:6.1f}s eta {eta:5.1f}s")
        self.stream.flush()

    def close(self):
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
