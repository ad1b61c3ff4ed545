"""The report as one static HTML page: inline CSS, every image a ``data:`` URI, no script, no link
to anything outside the file, every dataset string escaped."""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape

from kisa_lerobot.reporting.collect import EpisodeView, SegmentRow, SkillUsage
from kisa_lerobot.reporting.figures import color_of

CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 0 auto; max-width: 1100px; padding: 0 16px 48px;
       color: #1d1d1f; background: #fff; }
h1 { font-size: 22px; margin: 20px 0 4px; } h2 { font-size: 18px; margin: 28px 0 8px; }
h3 { font-size: 15px; margin: 12px 0 6px; }
.meta { color: #555; margin: 0 0 8px; } .note { color: #8a5a00; }
table { border-collapse: collapse; margin: 6px 0 12px; font-size: 13px; }
th, td { border-bottom: 1px solid #ddd; padding: 3px 10px 3px 4px; text-align: left; vertical-align: top; }
th { background: #f3f4f6; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.flag td { background: #fff4e5; }
.swatch { display: inline-block; width: 11px; height: 11px; border-radius: 2px; margin-right: 5px;
          vertical-align: -1px; }
.plots img { margin-right: 12px; } img.plot { max-width: 100%; }
.filmstrip { display: flex; gap: 8px; overflow-x: auto; padding: 4px 0 8px; }
.filmstrip figure { margin: 0; flex: none; } .filmstrip img { display: block; border: 3px solid #ccc; }
.filmstrip figcaption { font-size: 12px; max-width: 180px; }
section.episode { border-top: 2px solid #e5e7eb; }
nav a { margin-right: 10px; }
"""


@dataclass
class Page:
    title: str
    facts: list[tuple[str, str]]
    names: list[str]
    colors: list[str]
    threshold: float
    threshold_rule: str
    usage: list[SkillUsage]
    review: list[SegmentRow]
    plots: list[tuple[str, str]]  # (caption, data URI)
    metric_columns: list[tuple[str, str, float, int]]  # (key, label, scale, digits)
    metrics: dict[str, dict[str, float]] | None
    episodes: list[EpisodeView]
    episode_plots: dict[int, str]
    thumbnails: dict[int, list[tuple[int, str]]]


def _num(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _swatch(color: str) -> str:
    return f'<span class="swatch" style="background:{escape(color)}"></span>'


def _skill(page: Page, skill: int, name: str) -> str:
    return _swatch(color_of(page.colors, skill)) + escape(name)


def _review(page: Page) -> str:
    if not page.review:
        return "<p>No segment is of unknown skill or below the threshold.</p>"
    rows = "".join(
        f'<tr class="flag"><td><a href="#episode-{s.episode}">episode {s.episode}</a></td>'
        f'<td class="num">{s.start}–{s.end}</td><td>{_skill(page, s.skill, s.name)}</td>'
        f'<td class="num">{_num(s.confidence)}</td><td>{escape(s.flag)}</td></tr>'
        for s in page.review
    )
    return (
        "<table><tr><th>episode</th><th>frames</th><th>skill</th><th>confidence</th><th>why</th></tr>"
        f"{rows}</table>"
    )


def _usage(page: Page) -> str:
    rows = "".join(
        f"<tr><td>{_skill(page, u.skill, u.name)}</td><td class='num'>{u.segments}</td>"
        f"<td class='num'>{u.frames}</td><td class='num'>{u.mean_length:.1f}</td>"
        f"<td class='num'>{_num(u.mean_confidence)}</td></tr>"
        for u in page.usage
    )
    return (
        "<table><tr><th>skill</th><th>segments</th><th>frames</th><th>mean length</th>"
        f"<th>mean confidence</th></tr>{rows}</table>"
    )


def _metrics(page: Page) -> str:
    if not page.metrics:
        return ""
    cells = []
    for key, label, scale, digits in page.metric_columns:
        if key in page.metrics:
            m = page.metrics[key]
            value = (
                "n/a"
                if not math.isfinite(m["mean"])
                else f"{m['mean'] * scale:.{digits}f} ± {m['std'] * scale:.{digits}f}"
            )
            cells.append(
                f"<tr><td>{escape(label)}</td><td class='num'>{value}</td><td class='num'>{m['n']}</td></tr>"
            )
    return (
        "<h3>Against the ground truth (strict figures first: the free last keyframe left out)</h3>"
        "<table><tr><th>metric</th><th>mean ± std over episodes</th><th>episodes</th></tr>"
        + "".join(cells)
        + "</table>"
    )


def _episode(page: Page, ep: EpisodeView) -> str:
    title = f"Episode {ep.episode_index}"
    facts = f"{ep.annotation.length} frames, {len(ep.segments)} segments, {len(ep.annotation.keyframes)} keyframes"
    if ep.metrics:
        facts += (
            f"; strict F1@100 {_num(ep.metrics.get('strict_f1_100'), 2)}, F1@100 {_num(ep.metrics.get('f1_100'), 2)}"
            + (f", top-1 {_num(ep.metrics['top1'], 2)}" if "top1" in ep.metrics else "")
        )
    by_end = {s.end: s for s in ep.segments}
    figures = []
    for frame, uri in page.thumbnails.get(ep.episode_index, []):
        seg = by_end.get(frame)
        label = f"{seg.name} ({_num(seg.confidence, 2)})" if seg else "keyframe"
        color = color_of(page.colors, seg.skill) if seg else "#ccc"
        figures.append(
            f'<figure><img src="{uri}" alt="frame {frame}" style="border-color:{escape(color)}">'
            f"<figcaption>frame {frame} · {escape(label)}</figcaption></figure>"
        )
    strip = f'<div class="filmstrip">{"".join(figures)}</div>' if figures else ""
    rows = "".join(
        f"<tr{' class=flag' if s.flag else ''}><td class='num'>{s.position}</td><td class='num'>{s.start}–{s.end}</td>"
        f"<td>{_skill(page, s.skill, s.name)}</td><td class='num'>{_num(s.confidence)}</td><td>{escape(s.flag)}</td></tr>"
        for s in ep.segments
    )
    plot = page.episode_plots.get(ep.episode_index)
    return (
        f'<section class="episode" id="episode-{ep.episode_index}"><h2>{escape(title)}</h2>'
        f'<p class="meta">{escape(ep.task)}</p><p class="meta">{escape(facts)}</p>{strip}'
        + (
            f'<img class="plot" src="{plot}" alt="confidence and skill timeline of {escape(title)}">'
            if plot
            else ""
        )
        + "<table><tr><th>#</th><th>frames</th><th>skill</th><th>confidence</th><th></th></tr>"
        + rows
        + "</table></section>"
    )


def render(page: Page) -> str:
    facts = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in page.facts)
    plots = "".join(f'<img src="{uri}" alt="{escape(caption)}">' for caption, uri in page.plots)
    nav = " ".join(f'<a href="#episode-{ep.episode_index}">{ep.episode_index}</a>' for ep in page.episodes)
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{escape(page.title)}</title><style>{CSS}</style></head><body>"
        f"<h1>{escape(page.title)}</h1><table>{facts}</table>"
        f'<section id="review"><h2>Check first: {len(page.review)} segment(s) of unknown skill or below '
        f"confidence {page.threshold:.3f}</h2><p class='meta'>{escape(page.threshold_rule)}</p>{_review(page)}</section>"
        f'<section id="summary"><h2>Summary</h2>{_usage(page)}<div class="plots">{plots}</div>{_metrics(page)}</section>'
        f"<nav><h2>Episodes</h2>{nav}</nav>"
        + "".join(_episode(page, ep) for ep in page.episodes)
        + "</body></html>\n"
    )
