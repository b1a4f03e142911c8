"""``layertm preview`` / ``layertm plot`` on the command line: progress on stderr (and not with
--quiet), nothing on stdout, and bad output paths refused before any render."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.cli import main
from service.commands import preview as preview_command

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
COATED = EXAMPLES / "coated_gold.json"


def test_preview_shows_progress_on_stderr(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(preview_command, "PROGRESS_DELAY", 0.0)  # a long render, in effect
    out = tmp_path / "p.png"
    assert main(["preview", str(COATED), "-o", str(out), "--size", "16"]) == 0
    captured = capsys.readouterr()
    assert captured.out == ""  # piped stdout stays clean
    lines = [ln for ln in captured.err.splitlines() if ln.startswith("preview:")]
    assert len(lines) >= 2 and "100%" in lines[-1]
    assert "wrote" in captured.err and out.read_bytes()[:4] == b"\x89PNG"


def test_preview_quiet_and_quick_runs_print_no_bar(tmp_path, capsys, monkeypatch):
    out = tmp_path / "p.png"
    monkeypatch.setattr(preview_command, "PROGRESS_DELAY", 0.0)
    assert main(["preview", str(COATED), "-o", str(out), "--size", "16", "--quiet"]) == 0
    assert "preview:" not in capsys.readouterr().err
    monkeypatch.setattr(preview_command, "PROGRESS_DELAY", 60.0)  # a run shorter than the delay
    assert main(["preview", str(COATED), "-o", str(out), "--size", "16"]) == 0
    assert "preview:" not in capsys.readouterr().err


def test_preview_help_is_plain(capsys):
    assert main(["preview", "--help"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "--spp" in captured.out and "studio" in captured.out


@pytest.mark.parametrize("command", ["preview", "plot"])
def test_a_missing_folder_is_refused_before_the_render(command, tmp_path, capsys, monkeypatch):
    def no_render(*args, **kwargs):
        raise AssertionError("rendered before checking the output path")

    monkeypatch.setattr(f"service.commands.{command}.{command}", no_render)
    bad = tmp_path / "missing" / "x.png"
    assert main([command, str(COATED), "-o", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0] and "Traceback" not in err[0]
    assert not bad.parent.exists()
