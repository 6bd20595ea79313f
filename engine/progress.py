"""Progress on stderr for long commands (`hetflow run`, `hetflow voxelize`).

On a terminal: one bar redrawn in place at most every `redraw_s`, shown only once the job has
run for `delay_s`. Elsewhere (a log file, CI, a pipe): plain lines, sparse: one at each tenth
of the job and at most one per `log_every_s`, so a log gets a dozen lines, not thousands.
No third-party progress library: this is the whole need, and a dependency would be larger
than the module (tqdm redraws with carriage returns into logs unless told otherwise)."""
import sys
import time


class Progress:
    def __init__(self, total, label="", *, delay_s=2.0, stream=None, width=30, tty=None,
                 redraw_s=0.2, log_every_s=30.0, unit=""):
        self.total, self.label, self.delay_s = max(int(total), 0), label, delay_s
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.width, self.redraw_s, self.log_every_s, self.unit = width, redraw_s, log_every_s, unit
        self.start = time.perf_counter()
        self.shown = False
        self._last_s = -float("inf")
        self._last_tenth = 0

    def update(self, done):
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < self.delay_s:
            return
        if self.tty:
            if now - self._last_s >= self.redraw_s or done >= self.total:
                self._draw(done, elapsed)
                self._last_s = now
            return
        tenth = int(10 * done / self.total) if self.total else 10
        if tenth > self._last_tenth and (now - self._last_s >= self.log_every_s
                                         or done >= self.total or not self.shown):
            self._last_tenth, self._last_s = tenth, now
            self.shown = True
            self.stream.write(f"{self.label}: {done}/{self.total}{self.unit} "
                              f"({100 * done / max(self.total, 1):.0f}%) {elapsed:.1f} s\n")
            self.stream.flush()

    def _draw(self, done, elapsed):
        self.shown = True
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(frac * self.width)
        eta = elapsed / frac - elapsed if frac > 0 else float("inf")
        self.stream.write(f"\r{self.label} [{bar:<{self.width}}] {done}/{self.total}{self.unit} "
                          f"{elapsed:6.1f}s eta {eta:5.1f}s")
        self.stream.flush()

    def close(self):
        if self.shown and self.tty:
            self.stream.write("\n")
            self.stream.flush()
