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


def test_update_values_keeps_the_line_break_of_an_entry_without_a_comment():
    """The configuration writer (calibrate, identify) rewrites entries in place: an entry without
    a comment, such as a corner's flow mapping, keeps its line break."""
    from vertex_suspension.model.yamledit import update_values

    text = "Corners:\n  fr: {load_cell: true, load_share: 0.25}\n  fl: {load_cell: false}\nRover:\n  mass: 3.0  # lbs\n"
    new = update_values(text, {"Corners": {"fr": "{load_cell: true, load_share: 0.26}"}, "Rover": {"mass": 4.0}})
    assert new == ("Corners:\n  fr: {load_cell: true, load_share: 0.26}\n  fl: {load_cell: false}\n"
                   "Rover:\n  mass: 4.0  # lbs\n")
