"""``vertex-suspension calibrate``: the written configuration loads and keeps the landmarks."""
from __future__ import annotations

from vertex_suspension.cli import main
from vertex_suspension.model.params import load_config
from vertex_suspension.tools.landmarks import compute as landmarks


def test_calibrate_writes_a_loadable_configuration_that_keeps_the_landmarks(tmp_path, capsys):
    out = tmp_path / "fitted.yaml"
    assert main(["calibrate", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    text = out.read_text()
    assert "Appendix A.1" in text                      # the source file's comments are kept
    rows = landmarks.table(landmarks.compute(load_config(out).corner("fr")))
    assert all(r.ok for r in rows if r.id != "ch2")
