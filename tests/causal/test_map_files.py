"""A causal map's files (`celebi.causal.plots`): one naming for `celebi causal --out` and an
experiment's causal/, and figures that the map's JSON alone redraws byte for byte — what lets
`celebi experiment report --all` rebuild the documents' maps from committed data."""

from pathlib import Path

from celebi.causal.maps import CausalMap
from celebi.causal.plots import map_paths, render_map_figures, save_map_files
from celebi.experiments.maps_report import maps_markdown

COMMITTED = Path(__file__).parents[2] / "docs" / "data" / "causal" / "cpu" / "level-1.json"


def test_a_saved_map_is_its_json_and_two_figures_and_the_json_redraws_them_exactly(tmp_path):
    cmap = CausalMap.load(COMMITTED)
    paths = save_map_files(cmap, tmp_path / "maps" / "level-1")
    assert paths == map_paths(tmp_path / "maps" / "level-1")
    assert [p.name for p in paths.values()] == ["level-1.json", "level-1_map.png", "level-1_response.png"]
    first = {k: p.read_bytes() for k, p in paths.items()}
    assert CausalMap.load(paths["json"]).to_dict() == cmap.to_dict()
    for p in (paths["map"], paths["response"]):
        p.unlink()
    assert render_map_figures(paths["json"]) == {"map": paths["map"], "response": paths["response"]}
    assert paths["map"].read_bytes() == first["map"] and paths["response"].read_bytes() == first["response"]


def test_maps_that_share_a_start_state_are_one_table(tmp_path):
    """excavate-1…4 start from one state: their maps have one key and are shown once, named together."""
    cmap = CausalMap.load(COMMITTED)
    for name in ("level-1", "level-2"):
        cmap.save(tmp_path / f"{name}.json")
    text = maps_markdown(tmp_path)
    heading = f"**level-1, level-2** (60 rollouts, K = 3, {cmap.wall_time_s:.0f} s; key `{cmap.key}`)"
    assert text.startswith(heading)
    assert text.count("| θ |") == 1 and cmap.markdown() in text


def test_faithfulness_compares_signs_and_does_not_count_an_entry_undefined_in_one_map():
    """The profile's level-1 map has no peak (n/a); the default scene's calls the descent → peak entries
    strong: they are listed as n/a, not as agreeing."""
    from celebi.experiments.faithfulness import compare_maps, markdown

    folder = COMMITTED.parents[1]
    c = compare_maps(CausalMap.load(folder / "default" / "level-1.json"), CausalMap.load(COMMITTED))
    undefined = [r for r in c["entries"] if r["same_sign"] is None]
    assert {r["feature"] for r in undefined} == {"peak_start_m", "peak_end_m"}
    assert all(r["strength"][1] is None for r in undefined)
    assert c["compared"] == c["same_sign"] == 3 and c["undefined_in_one"] == 2
    text = markdown([("level-1", c)], None)
    assert "2 more strong in one map are undefined in the other (n/a)" in text
    entry = next(r for r in undefined if r["feature"] == "peak_start_m")
    signed = entry["polarity"][0] * entry["strength"][0]            # the default scene's, −0.24 today
    assert signed < 0 and f"| descend | peak_start_m | yes / no | {signed:+.2f} / n/a | n/a |" in text
