"""The assurance case drawn as SVG, with the GSN shapes (no plotting library needed).

Goals are rectangles, strategies parallelograms, solutions circles, contexts rounded
rectangles, assumptions and justifications ellipses marked A and J; an undeveloped goal or
strategy carries the hollow diamond below it. Supported claims are drawn green; undeveloped
ones filled red, unsupported ones outlined red: nothing red may be read as satisfied.

Two kinds of figure keep every one legible on an A4 page: :func:`overview_svg` (the top goal,
its contexts, a strategy per hazard and the goals under each) and :func:`strategy_svg` (one
strategy, its goals, and every goal's evidence: a goal per kind of verification and the
solution standing for the evidence, or the undeveloped diamond).
"""

from __future__ import annotations

import base64
from html import escape

from medvla_safety.outputs.assurance.model import AssuranceCase, Node, Status

__all__ = ["COLOURS", "data_uri", "overview_svg", "strategy_svg"]

COLOURS: dict[str, tuple[str, str]] = {
    Status.SUPPORTED.value: ("#2a7d2a", "#eaf5ea"),
    Status.UNSUPPORTED.value: ("#b22222", "#ffffff"),
    Status.UNDEVELOPED.value: ("#b22222", "#f6c9c9"),
    "context": ("#555555", "#f4f4f4"),
}
"""(stroke, fill) per status, and for contexts, assumptions and justifications."""

_FONT = 10.0
_LINE = 12.0


def _wrap(text: str, width: float, font: float = _FONT, max_lines: int = 5) -> list[str]:
    per_line = max(4, int(width / (font * 0.56)))
    lines: list[str] = []
    current = ""
    for word in text.split():
        if len(word) > per_line:
            word = word[: per_line - 1] + "…"
        if current and len(current) + 1 + len(word) > per_line:
            lines.append(current)
            current = word
        else:
            current = f"{current} {word}".strip()
    if current:
        lines.append(current)
    if len(lines) > max_lines:
        lines = [*lines[: max_lines - 1], lines[max_lines - 1][: per_line - 1] + "…"]
    return lines or [""]


class _Canvas:
    def __init__(self) -> None:
        self.parts: list[str] = []
        self.width = 0.0
        self.height = 0.0

    def _grow(self, x: float, y: float) -> None:
        self.width, self.height = max(self.width, x), max(self.height, y)

    def text(
        self, cx: float, top: float, lines: list[str], font: float = _FONT, bold: bool = False
    ) -> None:
        weight = ' font-weight="bold"' if bold else ""
        for i, line in enumerate(lines):
            self.parts.append(
                f'<text x="{cx:.1f}" y="{top + (i + 1) * font * 1.2 - 2:.1f}" '
                f'font-size="{font:.1f}" text-anchor="middle"{weight}>{escape(line)}</text>'
            )

    def text_left(self, x: float, top: float, lines: list[str], font: float) -> None:
        """Left-aligned small text (what a solution stands for, beside its circle)."""
        for i, line in enumerate(lines):
            self.parts.append(
                f'<text x="{x:.1f}" y="{top + (i + 1) * font * 1.2 - 2:.1f}" '
                f'font-size="{font:.1f}" fill="#333">{escape(line)}</text>'
            )

    def edge(self, x1: float, y1: float, x2: float, y2: float, context: bool = False) -> None:
        marker = "ctx" if context else "sup"
        self.parts.append(
            f'<line x1="{x1:.1f}" y1="{y1:.1f}" x2="{x2:.1f}" y2="{y2:.1f}" stroke="#333" '
            f'stroke-width="0.8" marker-end="url(#{marker})"/>'
        )

    def line(
        self, points: list[tuple[float, float]], arrow: bool = False, context: bool = False
    ) -> None:
        marker = f' marker-end="url(#{"ctx" if context else "sup"})"' if arrow else ""
        pts = " ".join(f"{px:.1f},{py:.1f}" for px, py in points)
        self.parts.append(
            f'<polyline points="{pts}" fill="none" stroke="#333" stroke-width="0.8"{marker}/>'
        )

    def node(
        self,
        n: Node,
        status: str,
        x: float,
        y: float,
        w: float,
        h: float,
        title: str,
        body: str,
        font: float = _FONT,
        grow: bool = False,
    ) -> float:
        """Draw ``n`` with its top-left corner at (x, y); return its height.

        With ``grow`` the height grows to fit the text.
        """
        stroke, fill = COLOURS[
            "context" if n.type in ("Context", "Assumption", "Justification") else status
        ]
        thick = 1.6 if status != "supported" else 1.0
        style = f'stroke="{stroke}" fill="{fill}" stroke-width="{thick}"'
        self.parts.append(f'<g id="{escape(n.id)}" class="gsn-{n.type.lower()} {status}">')
        self.parts.append(f"<title>{escape(n.id)}: {escape(status)}</title>")
        cx = x + w / 2
        inner = w - (24 if n.type in ("Strategy", "Assumption", "Justification") else 8)
        lines = (
            [*_wrap(title, inner, font, 1), *_wrap(body, inner, font - 1, 6)]
            if body
            else _wrap(title, inner, font, 2)
        )
        block = len(lines) * font * 1.2
        if grow:
            h = max(h, block + 8)
        if n.type == "Goal":
            self.parts.append(
                f'<rect x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" height="{h:.1f}" {style}/>'
            )
        elif n.type == "Strategy":
            s = 10.0
            pts = (
                f"{x + s:.1f},{y:.1f} {x + w:.1f},{y:.1f} "
                f"{x + w - s:.1f},{y + h:.1f} {x:.1f},{y + h:.1f}"
            )
            self.parts.append(f'<polygon points="{pts}" {style}/>')
        elif n.type == "Solution":
            r = min(w, h) / 2
            self.parts.append(f'<circle cx="{cx:.1f}" cy="{y + h / 2:.1f}" r="{r:.1f}" {style}/>')
        elif n.type == "Context":
            self.parts.append(
                f'<rect x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" height="{h:.1f}" '
                f'rx="{h / 2.5:.1f}" {style}/>'
            )
        else:
            self.parts.append(
                f'<ellipse cx="{cx:.1f}" cy="{y + h / 2:.1f}" rx="{w / 2:.1f}" '
                f'ry="{h / 2:.1f}" {style}/>'
            )
            self.text(x + w - 10, y + h / 2 - font / 2, [n.type[0]], font, bold=True)
        self.text(cx, y + max(2.0, (h - block) / 2), lines[:1], font, bold=True)
        if len(lines) > 1:
            self.text(cx, y + max(2.0, (h - block) / 2) + font * 1.2, lines[1:], font - 1)
        if status == Status.UNDEVELOPED.value and n.type in ("Goal", "Strategy"):
            d = 7.0
            by = y + h
            self.parts.append(
                f'<polygon points="{cx:.1f},{by:.1f} {cx + d:.1f},{by + d:.1f} '
                f"{cx:.1f},{by + 2 * d:.1f} "
                f'{cx - d:.1f},{by + d:.1f}" stroke="{stroke}" fill="#ffffff" stroke-width="1.4"/>'
            )
        self.parts.append("</g>")
        self._grow(x + w, y + h + 16)
        return h

    def svg(self, label: str) -> str:
        w, h = self.width + 10, self.height + 10
        defs = (
            '<defs><marker id="sup" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="6" '
            'markerHeight="6" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="#333"/></marker>'
            '<marker id="ctx" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="6" '
            'markerHeight="6" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="#fff" '
            'stroke="#333"/></marker></defs>'
        )
        return (
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0f}" height="{h:.0f}" '
            f'viewBox="0 0 {w:.0f} {h:.0f}" font-family="DejaVu Sans, sans-serif" '
            f'role="img" aria-label="{escape(label)}">{defs}'
            '<rect width="100%" height="100%" fill="#ffffff"/>' + "".join(self.parts) + "</svg>"
        )


def _label(case: AssuranceCase, n: Node, limit: int = 90) -> str:
    """A not-supported node's status and the start of why (the report's table has it all)."""
    status = case.status(n.id)
    why = case.why(n.id)
    text = f"{status.value}: {why}" if status is Status.UNDEVELOPED else status.value
    return text if len(text) <= limit else text[: limit - 1] + "…"


def overview_svg(case: AssuranceCase) -> str:
    """The top goal, its contexts, every strategy and the goals under each (ids and status)."""
    c = _Canvas()
    root = case.by_id[case.root]
    strategies = [case.by_id[s] for s in root.supported_by]
    col, gap = 122.0, 8.0
    width = max(len(strategies) * (col + gap), 700.0)
    gw, gh = 300.0, 56.0
    gx = (width - gw) / 2
    c.node(root, case.status(root.id).value, gx, 10, gw, gh, root.id, root.text)
    contexts = [case.by_id[i] for i in root.in_context_of]
    left = contexts[: (len(contexts) + 1) // 2]
    right = contexts[(len(contexts) + 1) // 2 :]
    for i, ctx in enumerate(left):
        cx = gx - 20 - (i + 1) * 160
        c.node(ctx, "context", cx + 10, 14, 150, 48, ctx.id, ctx.text, font=8.5)
        c.edge(gx, 10 + gh / 2, cx + 160, 38, context=True)
    for i, ctx in enumerate(right):
        cx = gx + gw + 20 + i * 160
        c.node(ctx, "context", cx, 14, 150, 48, ctx.id, ctx.text, font=8.5)
        c.edge(gx + gw, 10 + gh / 2, cx, 38, context=True)
    sy = 110.0
    for i, s in enumerate(strategies):
        x = i * (col + gap) + 5
        c.edge(gx + gw / 2, 10 + gh, x + col / 2, sy)
        text = s.text.replace("Argue over the risk controls of ", "risk controls of ")
        c.node(s, case.status(s.id).value, x, sy, col, 62, s.id, text, font=9)
        y = sy + 62 + 16
        bus = x + 10
        for child in case.children(s.id):
            status = case.status(child.id)
            c.line([(bus, sy + 62), (bus, y + 15), (x + 18, y + 15)], arrow=True)
            c.node(
                child,
                status.value,
                x + 18,
                y,
                col - 20,
                30,
                child.id.removeprefix("G-"),
                "",
                font=8,
            )
            y += 38 + (12 if status is Status.UNDEVELOPED else 0)
    return c.svg(f"Assurance case overview: {case.spec.id}")


def strategy_svg(case: AssuranceCase, strategy_id: str) -> str:
    """One strategy, its goals, and under each goal its evidence (goal → solution)."""
    c = _Canvas()
    s = case.by_id[strategy_id]
    goals = list(case.children(strategy_id))
    col, gap = 290.0, 14.0
    width = max(len(goals), 1) * (col + gap)
    sw = min(360.0, width - 10)
    sx = (width - sw) / 2
    c.node(s, case.status(s.id).value, sx, 10, sw, 50, s.id, s.text, font=9.5)
    for ctx_id in s.in_context_of:
        ctx = case.by_id[ctx_id]
        c.node(ctx, "context", sx + sw + 20, 8, 200, 54, ctx.id, ctx.text, font=8.5)
        c.edge(sx + sw - 5, 35, sx + sw + 20, 35, context=True)
    top = 90.0
    for i, g in enumerate(goals):
        x = i * (col + gap) + 5
        c.edge(sx + sw / 2, 60, x + col / 2, top)
        undeveloped = case.status(g.id) is Status.UNDEVELOPED
        text = f"{g.text}. {_label(case, g, 160)}" if undeveloped else g.text
        gh = c.node(g, case.status(g.id).value, x, top, col, 84, g.id, text, font=9, grow=True)
        y = top + gh + (26 if undeveloped else 12)
        if g.in_context_of:
            a = case.by_id[g.in_context_of[0]]
            many = len(g.in_context_of) > 1
            c.line([(x + col - 40, top + gh), (x + col - 40, y)], arrow=True, context=True)
            c.node(
                a,
                "context",
                x + col - 110,
                y,
                105,
                26,
                f"{len(g.in_context_of)} assumption" + ("s" if many else ""),
                "",
                font=8,
            )
            y += 30
        y += 8
        bus = x + 8
        for ev_goal in case.children(g.id):
            status = case.status(ev_goal.id).value
            if ev_goal.type == "Solution":  # the goal rests on a solution directly
                if status == Status.SUPPORTED.value:
                    c.line([(bus, top + gh), (bus, y + 16), (x + 16, y + 16)], arrow=True)
                    _solution(c, ev_goal, x + 16, y, x + col)
                    y += 44
                continue
            c.line([(bus, top + gh), (bus, y + 16), (x + 16, y + 16)], arrow=True)
            label = ev_goal.id.removeprefix(g.id + "-")
            body = "" if status == Status.SUPPORTED.value else _label(case, ev_goal)
            bw = 118.0
            bh = c.node(ev_goal, status, x + 16, y, bw, 32, label, body, font=8.5, grow=True)
            for sn in case.children(ev_goal.id):
                if case.status(sn.id) is Status.SUPPORTED:
                    c.edge(x + 16 + bw, y + 16, x + 16 + bw + 14, y + 16)
                    _solution(c, sn, x + 16 + bw + 14, y, x + col)
            y += bh + (26 if body else 12)
    return c.svg(f"Assurance case: {strategy_id}")


def _solution(c: _Canvas, sn: Node, x: float, y: float, right: float) -> None:
    """A supported solution: its circle, and what it stands for beside it."""
    assert sn.evidence is not None
    c.node(sn, Status.SUPPORTED.value, x, y, 36, 32, "Sn", "", font=8)
    lines = _wrap(sn.evidence.summary, right - x - 44, 7.0, 3)
    c.text_left(x + 40, y + 16 - len(lines) * 4.2, lines, 7.0)


def data_uri(svg: str) -> str:
    """An SVG as a ``data:`` URI (for an ``<img>`` in HTML and in WeasyPrint's PDF)."""
    return "data:image/svg+xml;base64," + base64.b64encode(svg.encode("utf-8")).decode("ascii")
