from handfusion.cli import main


def test_demo_runs_all_three_parts(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path), "--duration", "8", "--sequences", "1", "--frames", "60"]) == 0
    out = capsys.readouterr().out
    for part in ("part 1", "part 2", "part 3"):
        assert f"handfusion demo, {part}" in out
    assert "fixed plane below dynamic plane on mean" in out
    assert (tmp_path / "demo_session.mcap").stat().st_size > 1_000_000
    for line in ("visible", "fully_occluded", "glove-only angle error"):
        assert line in out
