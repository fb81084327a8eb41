"""Tokenizer and recursive-descent parser for the expression language.

Grammar (lowest precedence first)::

    expr     := implies
    implies  := or ("implies" implies)?            (right associative)
    or       := and ("or" and)*
    and      := not ("and" not)*
    not      := "not" not | cmp
    cmp      := sum (("==" | "!=" | "<" | "<=" | ">" | ">=") sum)?
    sum      := prod (("+" | "-") prod)*
    prod     := unary (("*" | "/") unary)*
    unary    := "-" unary | atom
    atom     := NUMBER | "true" | "false" | STRING | IDENT | IDENT "(" args ")"
              | "if" expr "then" expr "else" expr | "(" expr ")"

Errors are :class:`~medvla_safety.errors.SpecError` located in the spec file when the
expression came from one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

from medvla_safety.errors import SpecError, SpecIssue
from medvla_safety.runtime.expr.nodes import (
    And,
    Arith,
    Call,
    Cmp,
    EnumLit,
    Expr,
    Implies,
    Ite,
    Lit,
    Name,
    Neg,
    Not,
    Or,
)
from medvla_safety.runtime.expr.numeral import NumeralError, exact_numeral

__all__ = ["KEYWORDS", "Source", "parse"]

KEYWORDS: Final = frozenset({"and", "or", "not", "implies", "true", "false", "if", "then", "else"})
FUNCTIONS: Final = frozenset({"abs", "min", "max", "next", "enabled"})
MAX_LENGTH: Final = 4096
MAX_DEPTH: Final = 64


@dataclass(frozen=True, slots=True)
class Source:
    """Where an expression's text came from, to locate errors in the spec file.

    Attributes:
        text: The expression text.
        file: The spec file, if any.
        line: 1-based line where ``text`` starts in ``file``.
        column: 1-based column where ``text`` starts in ``file``.
        path: The document path (``functions.INSERT.requires[0]``).
    """

    text: str
    file: str | None = None
    line: int | None = None
    column: int | None = None
    path: str | None = None

    def issue(self, message: str, offset: int | None = None, hint: str | None = None) -> SpecIssue:
        """A :class:`SpecIssue` at character ``offset`` of the text."""
        line, column = self.line, self.column
        if offset is not None and line is not None and column is not None:
            before = self.text[:offset]
            nl = before.count("\n")
            if nl:
                line += nl
                column = offset - before.rfind("\n")
            else:
                column += offset
        if self.file is None and line is None and offset is not None:
            message = f"{message} (at offset {offset} of {self.text!r})"
        return SpecIssue(message, self.file, line, column, self.path, hint)

    def error(self, message: str, offset: int | None = None, hint: str | None = None) -> SpecError:
        """A :class:`SpecError` at character ``offset`` of the text."""
        return SpecError([self.issue(message, offset, hint)])


_TOKEN = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<num>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)
  | (?P<str>'[^'\n]*'|"[^"\n]*")
  | (?P<ident>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<op>==|!=|<=|>=|<|>|\+|-|\*|/|\(|\)|,)
    """,
    re.VERBOSE,
)


@dataclass(frozen=True, slots=True)
class _Tok:
    kind: str  # num, str, ident, kw, op, end
    text: str
    pos: int


def _tokenize(src: Source) -> list[_Tok]:
    text = src.text
    toks: list[_Tok] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            ch = text[pos]
            hint = None
            if ch in "&|!":
                hint = "use the words 'and', 'or', 'not'"
            elif ch == "=":
                hint = "use '==' to compare"
            raise src.error(f"unexpected character {ch!r}", pos, hint)
        kind = m.lastgroup or ""
        if kind != "ws":
            value = m.group()
            if kind == "ident" and value in KEYWORDS:
                kind = "kw"
            toks.append(_Tok(kind, value, pos))
        pos = m.end()
    toks.append(_Tok("end", "", len(text)))
    return toks


class _Parser:
    def __init__(self, src: Source) -> None:
        self.src = src
        self.toks = _tokenize(src)
        self.i = 0
        self.depth = 0

    # helpers
    def peek(self) -> _Tok:
        return self.toks[self.i]

    def take(self) -> _Tok:
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def at(self, kind: str, text: str | None = None) -> bool:
        tok = self.peek()
        return tok.kind == kind and (text is None or tok.text == text)

    def expect(self, kind: str, text: str, what: str) -> _Tok:
        tok = self.peek()
        if tok.kind != kind or tok.text != text:
            found = "end of expression" if tok.kind == "end" else repr(tok.text)
            raise self.src.error(f"expected {what}, found {found}", tok.pos)
        return self.take()

    def enter(self, pos: int) -> None:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise self.src.error(f"expression nested deeper than {MAX_DEPTH} levels", pos)

    # grammar
    def parse(self) -> Expr:
        expr = self.implies()
        tok = self.peek()
        if tok.kind != "end":
            hint = "combine conditions with 'and' / 'or'" if tok.kind in ("ident", "num") else None
            raise self.src.error(
                f"unexpected {tok.text!r} after a complete expression", tok.pos, hint
            )
        return expr

    def implies(self) -> Expr:
        self.enter(self.peek().pos)
        left = self.or_()
        if self.at("kw", "implies"):
            tok = self.take()
            right = self.implies()
            left = Implies(left, right, pos=tok.pos)
        self.depth -= 1
        return left

    def or_(self) -> Expr:
        first = self.and_()
        args = [first]
        while self.at("kw", "or"):
            self.take()
            args.append(self.and_())
        return first if len(args) == 1 else Or(tuple(args), pos=first.pos)

    def and_(self) -> Expr:
        first = self.not_()
        args = [first]
        while self.at("kw", "and"):
            self.take()
            args.append(self.not_())
        return first if len(args) == 1 else And(tuple(args), pos=first.pos)

    def not_(self) -> Expr:
        if self.at("kw", "not"):
            tok = self.take()
            self.enter(tok.pos)
            arg = self.not_()
            self.depth -= 1
            return Not(arg, pos=tok.pos)
        return self.cmp()

    def cmp(self) -> Expr:
        left = self.sum()
        tok = self.peek()
        if tok.kind == "op" and tok.text in ("==", "!=", "<", "<=", ">", ">="):
            self.take()
            right = self.sum()
            nxt = self.peek()
            if nxt.kind == "op" and nxt.text in ("==", "!=", "<", "<=", ">", ">="):
                raise self.src.error(
                    "comparisons do not chain", nxt.pos, "write 'a <= b and b <= c'"
                )
            return Cmp(tok.text, left, right, pos=tok.pos)  # type: ignore[arg-type]
        return left

    def sum(self) -> Expr:
        left = self.prod()
        while self.peek().kind == "op" and self.peek().text in ("+", "-"):
            tok = self.take()
            left = Arith(tok.text, left, self.prod(), pos=tok.pos)  # type: ignore[arg-type]
        return left

    def prod(self) -> Expr:
        left = self.unary()
        while self.peek().kind == "op" and self.peek().text in ("*", "/"):
            tok = self.take()
            left = Arith(tok.text, left, self.unary(), pos=tok.pos)  # type: ignore[arg-type]
        return left

    def unary(self) -> Expr:
        if self.at("op", "-"):
            tok = self.take()
            self.enter(tok.pos)
            arg = self.unary()
            self.depth -= 1
            if isinstance(arg, Lit) and not isinstance(arg.value, bool):
                return Lit(-arg.value, pos=tok.pos)
            return Neg(arg, pos=tok.pos)
        return self.atom()

    def atom(self) -> Expr:
        tok = self.peek()
        if tok.kind == "num":
            self.take()
            try:
                return Lit(exact_numeral(tok.text), pos=tok.pos)
            except NumeralError as exc:
                raise self.src.error(str(exc), tok.pos) from None
        if tok.kind == "str":
            self.take()
            return EnumLit(tok.text[1:-1], pos=tok.pos)
        if tok.kind == "kw":
            if tok.text in ("true", "false"):
                self.take()
                return Lit(tok.text == "true", pos=tok.pos)
            if tok.text == "if":
                self.take()
                self.enter(tok.pos)
                cond = self.implies()
                self.expect("kw", "then", "'then'")
                then = self.implies()
                self.expect("kw", "else", "'else'")
                orelse = self.implies()
                self.depth -= 1
                return Ite(cond, then, orelse, pos=tok.pos)
            raise self.src.error(f"unexpected keyword {tok.text!r}", tok.pos)
        if tok.kind == "ident":
            self.take()
            if self.at("op", "("):
                if tok.text not in FUNCTIONS:
                    raise self.src.error(
                        f"unknown function {tok.text!r}",
                        tok.pos,
                        "the language has abs, min, max, next and enabled",
                    )
                self.take()
                self.enter(tok.pos)
                args: list[Expr] = []
                if not self.at("op", ")"):
                    args.append(self.implies())
                    while self.at("op", ","):
                        self.take()
                        args.append(self.implies())
                self.expect("op", ")", "')'")
                self.depth -= 1
                return Call(tok.text, tuple(args), pos=tok.pos)
            return Name(tok.text, pos=tok.pos)
        if tok.kind == "op" and tok.text == "(":
            self.take()
            self.enter(tok.pos)
            inner = self.implies()
            self.expect("op", ")", "')'")
            self.depth -= 1
            return inner
        if tok.kind == "end":
            raise self.src.error("expression ends too early", tok.pos)
        raise self.src.error(f"unexpected {tok.text!r}", tok.pos)


def parse(text: str | Source) -> Expr:
    """Parse expression text into a surface AST (resolve it with :func:`check`).

    Args:
        text: The expression, or a :class:`Source` that also says where it came from.

    Raises:
        SpecError: On a syntax error, located in the source.

    Example:
        >>> parse("abs(err_x_um) <= 7 and camera_ok").__class__.__name__
        'And'
    """
    src = text if isinstance(text, Source) else Source(text)
    if not isinstance(src.text, str):
        raise SpecError([src.issue(f"an expression must be text, not {type(src.text).__name__}")])
    if not src.text.strip():
        raise src.error("empty expression")
    if len(src.text) > MAX_LENGTH:
        raise src.error(f"expression longer than {MAX_LENGTH} characters")
    return _Parser(src).parse()
