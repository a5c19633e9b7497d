"""``--plot`` of ``fit`` and ``control pulse-balance``: a PNG of a readable size, built
without pyplot (MPLBACKEND=Agg in CI)."""

from __future__ import annotations

import struct
from pathlib import Path
from types import SimpleNamespace

import pytest

from pendulum_twin.cli import main
from pendulum_twin.physics.param_files import preset

FIX = Path(__file__).resolve().parent / "fixtures" / "rig"


def png_size(path) -> tuple[int, int]:
    """(width, height) [pixels] from a PNG's header; fails if the file is not a PNG."""
    head = Path(path).read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", head
    return struct.unpack(">II", head[16:24])


def test_pulse_balance_plot_is_a_png_of_the_run(tmp_path, capsys):
    png = tmp_path / "pb.png"
    assert main(["control", "pulse-balance", "--preset", "lab1", "--duration", "3", "--plot", str(png)]) == 0
    assert f"wrote {png}" in capsys.readouterr().out
    w, h = png_size(png)
    assert w >= 800 and h >= 700 and png.stat().st_size > 30_000  # three panels with lines, not a blank
    assert not list(tmp_path.glob(".*"))  # written through a temporary file renamed at the end


def test_pulse_balance_plot_is_checked_before_the_run(tmp_path, capsys):
    assert main(["control", "pulse-balance", "--preset", "lab1", "--plot", str(tmp_path / "pb.txt")]) == 2
    assert "--plot" in capsys.readouterr().err and not (tmp_path / "pb.txt").exists()


def test_fit_figure_replays_each_used_recording_once_and_names_the_others(tmp_path):
    from pendulum_twin.commands.fit import write_fit_figure
    used = SimpleNamespace(name="pulse_L50_2.3cm.csv[pulses 0.7-3.3 s]")
    res = SimpleNamespace(params=preset("rig"), success=True, per_recording=[used])
    png = tmp_path / "fit.png"
    paths = [FIX / "pulse_L50_2.3cm.csv", FIX / "pulse_L50_2.3cm.csv", FIX / "calib_hand_rotation_up.csv"]
    write_fit_figure(res, paths, png)  # the calibration file was not fitted from: no row
    w, h = png_size(png)
    assert w >= 1200 and 300 <= h <= 500 and png.stat().st_size > 30_000  # one row of two panels


@pytest.mark.slow
def test_fit_cli_plot(tmp_path):
    png = tmp_path / "fit.png"
    main(["-q", "fit", str(FIX / "swing_90deg_b.csv"), "--free", "pendulum.dry", "--start", "params",
          "--preset", "rig", "--max-nfev", "1", "--write-failed", "--out", str(tmp_path / "f.toml"),
          "--plot", str(png)])
    w, h = png_size(png)
    assert w >= 1200 and h >= 300 and png.stat().st_size > 30_000
