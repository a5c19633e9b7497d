"""The play window's files: recordings (the key c or F5, ``--record``) and the screenshot.

:class:`RecordingMixin` gives :class:`~.viewer.Viewer` its recorder
(:class:`~pendulum_twin.sim.live.CsvRecorder`): FILE.csv, then FILE-2.csv, FILE-3.csv ...
after each stop or restart, or ``play-YYYYmmdd-HHMMSS.csv``; and ``screenshot``.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import OutputError
from ..sim.live import CsvRecorder, numbered_path


class RecordingMixin:
    """Recording and screenshots of :class:`~.viewer.Viewer` (its ``twin``, ``pg``,
    ``surface``, ``record_path``, ``_record_count``, ``recorder``, ``written``)."""

    def start_recording(self) -> Path:
        if self.recorder is not None:
            return self.recorder.path
        self._record_count += 1
        if self.record_path is not None:
            path = numbered_path(self.record_path, self._record_count)
        else:
            path = Path(time.strftime("play-%Y%m%d-%H%M%S.csv"))
            n = 1
            while path.exists():
                n += 1
                path = Path(time.strftime(f"play-%Y%m%d-%H%M%S-{n}.csv"))
        self.recorder = CsvRecorder(path, self.twin.params)
        return path

    def stop_recording(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.written.append(self.recorder.path)
            self.recorder = None

    def toggle_recording(self) -> None:
        if self.recorder is None:
            self.start_recording()
        else:
            self.stop_recording()

    def screenshot(self, path: str | Path) -> Path:
        path = Path(path)
        try:
            self.pg.image.save(self.surface, str(path))
        except Exception as exc:  # pygame.error: unknown extension, unwritable directory
            raise OutputError(f"screenshot {path}: cannot save the image ({exc})", argument="screenshot") from None
        return path
