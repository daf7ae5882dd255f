"""The soak's short version (the long one is `python -m agents.soak`, a benchmark, previews at their
full 30 Hz): a few execute-and-measure cycles with the camera's preview on (at 5 Hz here, so the
suite's timing tests on the other core keep their CPU) and a recording: every cycle completed, the
previews flowing throughout, the recording closed whole.

Run: ``.venv/bin/python -m pytest tests/agents/test_soak.py -q -p no:xdist``.
"""

from agents.soak import markdown, soak


def test_a_short_soak_completes_every_cycle_with_previews_flowing(tmp_path):
    data = soak(3, tmp_path, record=True, progress=False, preview_hz=5.0)
    rows, s = data["cycles"], data["summary"]
    assert [r["status"] for r in rows] == [0, 0, 0] and s["failed"] == [], [r["error"] for r in rows]
    counts = [r["previews"] for r in rows]
    assert all(b > a for a, b in zip([0, *counts], counts, strict=False)), counts  # during every cycle
    assert {"robot agent", "world", "planning worker", "camera agent", "client"} <= set(s["rss_mb"])
    assert all(r["rss_mb"]["world"] > 0 for r in rows)
    assert "| world |" in markdown(data)
    assert (tmp_path / "bag" / "metadata.yaml").is_file()  # the recording closed whole
