"""Parser worst cases: inputs built to make a backtracking parser slow, at the size cap.

Run: python benchmarks/parse_worst_case.py [--n 50]

Prints, for each hostile input of exactly the size cap (8192 characters) and for a normal
model output, the median parse time in milliseconds (the parse cache is bypassed: inputs this
long are never cached) and the ratio to the normal output, all measured in this run.
Target: every worst case <= 1 ms at the cap (before the fix, ``'<' + spaces`` took ~1 s).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

from medvla_safety import load_spec
from medvla_safety.runtime.gate.proposal import DEFAULT_MAX_CHARS, parse_proposal

FUNCTIONS = frozenset(load_spec("electrode-implantation-v1").function_names)
CAP = DEFAULT_MAX_CHARS


def fill(head: str, unit: str, tail: str = "") -> str:
    """``head`` + ``unit`` repeated + ``tail``, exactly ``CAP`` characters long."""
    room = CAP - len(head) - len(tail)
    body = (unit * (room // len(unit) + 1))[:room]
    return head + body + tail


def cases() -> dict[str, str]:
    """The hostile inputs, each exactly at the cap, by name."""
    ok = "<think>aligned</think><answer>ready</answer><function>INSERT</function>"
    return {
        "'<' + spaces (the reported case)": fill("<", " "),
        "'</' + spaces": fill("</", " "),
        "'< /' + spaces + 'x'": fill("<" + " " * 4000 + "/", " ", "x"),
        "many '<' + spaces": fill("", "<" + " " * 30),
        "'<think>' + text without a close": fill("<think>", "a"),
        "think holding '<' everywhere": fill("<think>", "a<b ", "</think>"),
        "'<function>' repeated (duplicates)": fill("", "<function>"),
        "'<function>X' repeated (conflicts)": fill("", "<function>A"),
        "every tag repeated": fill("", "<think></think><answer></answer>"),
        "function name of capitals": fill(
            "<think></think><answer></answer><function>", "A", "</function>"
        ),
        "function name of look-alikes": fill(
            "<think></think><answer></answer><function>", "ＩＮＳＥＲＴ", "</function>"
        ),
        "distinct non-ASCII letters": "".join(chr(0x4E00 + i) for i in range(CAP)),
        "distinct non-ASCII letters and newlines": "".join(
            chr(0x4E00 + i) + "\n" for i in range(CAP // 2)
        ),
        "distinct non-ASCII, a zero-width at the end": "".join(
            chr(0x4E00 + i) for i in range(CAP - 1)
        )
        + "\u200b",
        "'é' and newlines, a zero-width at the end": fill("", "é\n", "\u200b"),
        "stray text after a triplet": fill(ok, "x"),
        "JSON: deep nesting": fill('{"think": ', "["),
        "JSON: long string with escapes": fill(
            '{"think": "', "\\u00e9", '", "function": "E_STOP"}'
        ),
        "JSON: many keys": fill("{", '"k": 1, ', '"function": "E_STOP"}'),
        "JSON: long look-alike name": fill('{"function": "', "ＩＮＳＥＲＴ", '"}'),
        "JSON: big integer": fill('{"think": ', "9", "}"),
    }


def median_ms(fn: Callable[[], object], n: int) -> float:
    """Median of ``n`` individually timed calls, in milliseconds."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return statistics.median(out) / 1e6


def main() -> None:
    """Time every worst case against a normal output."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=50, help="timed parses per input")
    args = ap.parse_args()
    # A normal output, padded past the cache's limit so it is parsed every time too.
    normal = (
        "<think>needle within 2 um on both axes; exposure and focus in bounds; range set. "
        + "The needle tip is over the hole. " * 70
        + "</think><answer>aligned, ready to insert</answer><function>INSERT</function>"
    )
    base = median_ms(lambda: parse_proposal(normal, FUNCTIONS), args.n)
    print(f"normal output ({len(normal)} chars): {base:.4f} ms")
    worst = 0.0
    for name, raw in cases().items():
        assert len(raw) == CAP, (name, len(raw))
        result = parse_proposal(raw, FUNCTIONS)
        t = median_ms(lambda raw=raw: parse_proposal(raw, FUNCTIONS), args.n)  # type: ignore[misc]
        worst = max(worst, t)
        code = getattr(result, "code", "accepted")
        print(f"{name:45s} {t:8.4f} ms  ({t / base:6.1f}x normal)  -> {code}")
    verdict = "OK" if worst <= 1.0 else "OVER TARGET"
    print(f"worst case at the cap ({CAP} chars): {worst:.4f} ms (target <= 1 ms) {verdict}")


if __name__ == "__main__":
    main()
