"""The causal maps as docs/optimisation.md shows them, made from their saved JSON alone.

A folder of maps is an experiment's ``OUT/causal`` (the maps its guided runs used) or what
`celebi causal --out` wrote: ``<label>.json`` beside its two figures (`celebi.causal.plots.map_paths`).
Here each map becomes one signed-strength table, its figures are redrawn from the JSON, and two
folders of maps of the same tasks (the default scene's and a cheap profile's) are compared entry by
entry (`celebi.experiments.faithfulness`). `celebi experiment report --all` writes all of it, so the
maps of §6 and the faithfulness of §8 are rebuilt like the comparison's tables.
"""

from __future__ import annotations

from pathlib import Path

from celebi.causal.maps import CausalMap
from celebi.experiments.faithfulness import compare_maps, markdown


def _order(path: Path) -> tuple:
    """Excavation before levelling, then by task number, then the default map before a variant's."""
    label = path.stem
    return (not label.startswith("excavate"), label.split("@")[0], label)


def map_files(folder: str | Path) -> list[Path]:
    """The saved maps of ``folder`` in the document's order (none if it has no maps)."""
    folder = Path(folder)
    return sorted(folder.glob("*.json"), key=_order) if folder.is_dir() else []


def maps_markdown(folder: str | Path) -> str:
    """One table per distinct map of ``folder`` (tasks with one start state share one: the same key):
    the signed strength (polarity × mean |ACE|) of every parameter on every feature, * = strong, with
    what the map cost."""
    by_key: dict[str, tuple[list[str], CausalMap]] = {}
    for path in map_files(folder):
        cmap = CausalMap.load(path)
        by_key.setdefault(cmap.key, ([], cmap))[0].append(path.stem)
    parts = []
    for key, (labels, cmap) in by_key.items():
        parts.append(f"**{', '.join(labels)}** ({cmap.rollouts} rollouts, K = {cmap.config.samples}, "
                     f"{cmap.wall_time_s:.0f} s; key `{key}`):\n\n{cmap.markdown()}")
    return "\n\n".join(parts)


def map_figure_paths(folder: str | Path) -> list[Path]:
    """Where `redraw_figures` draws each map's two figures of ``folder``."""
    from celebi.causal.plots import map_paths

    return [p for path in map_files(folder) for name, p in map_paths(path.with_suffix("")).items()
            if name != "json"]


def redraw_figures(folder: str | Path) -> list[Path]:
    """Every map's heat map and response figure of ``folder``, redrawn from its JSON."""
    from celebi.causal.plots import render_map_figures

    return [p for path in map_files(folder) for p in render_map_figures(path).values()]


def faithfulness_markdown(reference: str | Path, profile: str | Path,
                          labels: tuple[str, str] = ("default", "profile")) -> str:
    """For every map label present in both folders: which entries strong in either map have the same
    sign in both (`celebi.experiments.faithfulness.compare_maps`)."""
    ours = {p.stem: p for p in map_files(profile)}
    pairs = [(p.stem, compare_maps(CausalMap.load(p), CausalMap.load(ours[p.stem])))
             for p in map_files(reference) if p.stem in ours]
    return markdown(pairs, None, labels).strip()
