"""Files that hold nothing usable get one clear line and a non-zero exit from every command that
reads runs (``analyze``, ``movie``, ``replay``); a truncated recording is read up to its cut."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flockz.cli.main import main
from flockz.exitcodes import EXIT_OK, EXIT_USAGE

COMMANDS = {
    "analyze": lambda path, tmp: ["analyze", str(path), "--out", str(tmp / "a")],
    "movie": lambda path, tmp: ["movie", str(path), "-o", str(tmp / "m.gif"), "--speed", "60", "--fps", "2"],
    "replay": lambda path, tmp: ["replay", str(path), "--rate", "0", "--wait-matching", "0"],
}


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo's recording (120 s, 10 drones), written by the batch engine."""
    out = tmp_path_factory.mktemp("rec")
    assert main(["sim", "demo", "--out", str(out), "--record", str(out / "demo.mcap")]) == EXIT_OK
    return out / "demo.mcap"


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out + captured.err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_file_that_is_not_mcap_is_named_as_such(command: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_text("garbage\n")
    code, text = run(COMMANDS[command](bad, tmp_path), capsys)
    assert code == EXIT_USAGE
    assert f"{bad}: not an MCAP file" in text and "Traceback" not in text


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_missing_file_is_named(command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = run(COMMANDS[command](tmp_path / "nowhere.mcap", tmp_path), capsys)
    assert code == EXIT_USAGE and "no such file" in text


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_mcap_file_with_no_message_is_refused(command: str, recording: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(recording.read_bytes()[:300])  # the magic and the header, no message
    code, text = run(COMMANDS[command](empty, tmp_path), capsys)
    assert code == EXIT_USAGE and "no message" in text


def _cut(recording: Path, tmp_path: Path, fraction: float) -> Path:
    data = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    return cut


def test_analyze_of_a_recording_cut_inside_the_transient_says_why_and_reports_numbers(
        recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cut = _cut(recording, tmp_path, 0.4)  # about 48 s of the 120-s flight, T_skip = 60 s
    code, text = run(COMMANDS["analyze"](cut, tmp_path), capsys)
    assert code == EXIT_OK, text
    assert "truncated" in text
    assert "less than the transient T_skip = 60 s" in text
    assert "nan" not in text.lower()
    p_line = next(line for line in text.splitlines() if "mean polarization P" in line)
    assert 0.0 <= float(p_line.split()[-1]) <= 1.0


@pytest.mark.parametrize("command", ["movie", "replay"])
def test_movie_and_replay_read_a_cut_recording_up_to_its_cut(command: str, recording: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    cut = _cut(recording, tmp_path, 0.4)
    code, text = run(COMMANDS[command](cut, tmp_path), capsys)
    assert code == EXIT_OK, text
    assert "Traceback" not in text
    if command == "replay":
        assert "truncated" in text
        published = int(text.split(" messages published")[0].split()[-1])
        assert published > 0
    else:
        assert (tmp_path / "m.gif").stat().st_size > 1000


def test_an_npz_that_is_not_a_flockz_run_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.arange(3.0))
    code, text = run(["movie", str(foreign), "-o", str(tmp_path / "m.gif")], capsys)
    assert code == EXIT_USAGE
    assert f"{foreign}: not a flockz run" in text and "Traceback" not in text
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip" * 10)
    code, text = run(["movie", str(junk), "-o", str(tmp_path / "m.gif")], capsys)
    assert code == EXIT_USAGE and f"{junk}: not a flockz run" in text


def test_a_good_recording_still_analyzes_without_a_transient_note(
        recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = run(COMMANDS["analyze"](recording, tmp_path), capsys)
    assert code == EXIT_OK and "transient" not in text and "truncated" not in text
    p_line = next(x for x in text.splitlines() if "mean polarization P" in x)
    assert not math.isnan(float(p_line.split()[-1]))
