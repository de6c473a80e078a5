import json

import pytest

from handfusion.cli import main


@pytest.mark.slow
def test_demo_runs_all_three_parts(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path), "--duration", "8", "--sequences", "1", "--frames", "60"]) == 0
    out = capsys.readouterr().out
    for part in ("part 1", "part 2", "part 3"):
        assert f"handfusion demo, {part}" in out
    assert "fixed plane below dynamic plane on mean" in out
    assert (tmp_path / "demo_session.mcap").stat().st_size > 1_000_000
    for line in ("visible", "fully_occluded", "fused", "glove_calibrated", "report: open"):
        assert line in out
    summary = json.loads((tmp_path / "demo_evaluation.json").read_text())
    fused = summary["scenarios"]["all"]["fused"]
    assert fused["frames"] > 0.9 * 8 * 60 and 0 < fused["mpjpe_mm"] < 100
    assert (tmp_path / "report" / "index.html").exists()
    assert (tmp_path / "report" / "figure1.png").stat().st_size > 0
    assert 'src="figure1.png"' in (tmp_path / "report" / "index.html").read_text()
