"""The I++ DME wire format (VDMA 8722; the session layer of I++ DME 1.4): command lines in,
response lines out, and the standard's pre-defined errors.

A line is printable ASCII ended by CR LF. A client's line is a tag, one space (position 6), and
one method call: `00012 PtMeas(X(10), Y(0), Z(-5), IJK(1, 0, 0))`. A tag is five digits
(00001-99999) for the ordinary queue, or E and four digits (E0001-E9999) for the fast queue of
event methods (AbortE, GetErrStatusE …), which the server handles as they arrive, ahead of the
queue. Arguments are numbers, "strings", bare names and named groups `Name(args)` whose name may
be dotted (`Tool.PtMeasPar.Approach()`); spaces are allowed around commas and parentheses.

The server answers each line with its tag: `&` (acknowledged, at once), `#` data lines, `%`
(the transaction complete), or `! Error(severity, number, "cause", "text")`. A line whose tag
cannot be read is answered with the server's event tag E0000. Errors of severity 2 and above
put the session in the error state: nothing more runs until ClearAllErrors().
"""

from __future__ import annotations

import re
from dataclasses import dataclass

SERVER_TAG = "E0000"  # the tag of what the server says unasked, and of lines without a tag
MAX_LINE = 65_536  # characters: a longer line is refused (0008) and the server reads on

# The pre-defined errors this server raises (the standard's number, its severity, its text).
# Severity: 0 information, 1 warning, 2 error (ClearAllErrors to continue), 3 a critical error
# (user action needed), 9 fatal.
ERRORS: dict[str, tuple[int, str]] = {
    "0001": (2, "Illegal tag"),
    "0002": (2, "No space at pos. 6"),
    "0006": (2, "Transaction aborted (Use ClearAllErrors To Continue)"),
    "0007": (3, "Illegal character"),
    "0008": (3, "Protocol error"),
    "0500": (3, "Emergency stop"),
    "0501": (3, "Unsupported command"),
    "0502": (3, "Incorrect arguments"),
    "0503": (9, "Controller communications failure"),
    "0505": (3, "Argument not recognized"),
    "0506": (3, "Argument not supported"),
    "0508": (3, "Bad context"),
    "0509": (3, "Bad argument"),
    "0510": (3, "Bad property"),
    "0511": (3, "Error processing method"),
    "0512": (1, "No daemons are active"),
    "0513": (2, "Daemon does not exist"),
    "0514": (2, "Use ClearAllErrors to continue"),
    "0515": (2, "Daemon already exists"),
    "1000": (3, "Machine in error state"),
    "1001": (2, "Illegal touch"),
    "1006": (2, "Surface not found"),
    "1007": (3, "Theta out of range"),
    "1008": (3, "Target position out of machine volume"),
    "1010": (2, "Vector has no norm"),
    "1013": (3, "Coordinate system not found"),
    "1502": (3, "Tool not found"),
    "1503": (3, "Tool not defined"),
    "2001": (2, "Head error excessive force"),
}


class DmeError(Exception):
    """One of the standard's errors, for the response line `! Error(...)`: its number, the method
    that raised it (the cause) and what happened, in words."""

    def __init__(self, number: str, cause: str = "", detail: str = ""):
        self.number = number
        self.severity, self.title = ERRORS[number]
        self.cause = cause
        self.detail = detail
        self.data: list[str] = []  # data lines sent before the error (a scan's points so far)
        super().__init__(f"{number} {self.title}: {detail}" if detail else f"{number} {self.title}")

    def line(self, tag: str) -> str:
        """The response line: the standard's text, with what happened after it."""
        text = f"{self.title}: {self.detail}" if self.detail else self.title
        cause = _quoted(self.cause)
        return f'{tag} ! Error({self.severity}, {self.number}, "{cause}", "{_quoted(text)}")'


@dataclass(frozen=True)
class Text:
    """A quoted string argument."""

    value: str


@dataclass(frozen=True)
class Name:
    """A bare name argument (an enumeration value, a coordinate system, an event tag)."""

    value: str


@dataclass(frozen=True)
class Call:
    """A method, or a named group of arguments: `X(10.5)`, `Tool.PtMeasPar.Approach()`."""

    name: str
    args: tuple[Term, ...] = ()

    def number(self, cause: str) -> float:
        """The group's one number (X(10.5) → 10.5); 0509 otherwise."""
        if len(self.args) != 1 or not isinstance(self.args[0], float):
            raise DmeError("0509", cause, f"{self.name}() takes one number")
        return self.args[0]

    def numbers(self, count: int, cause: str) -> tuple[float, ...]:
        if len(self.args) != count or not all(isinstance(a, float) for a in self.args):
            raise DmeError("0509", cause, f"{self.name}() takes {count} numbers")
        return tuple(float(a) for a in self.args)  # type: ignore[arg-type]


Term = float | Text | Name | Call


@dataclass(frozen=True)
class Command:
    """A parsed client line: its tag (event tags start with E), its method and the line."""

    tag: str
    method: Call
    line: str

    @property
    def event(self) -> bool:
        return self.tag.startswith("E")


_TAG = re.compile(r"(\d{5}|E\d{4})")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*(?:\.[A-Za-z][A-Za-z0-9]*)*")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[Ee][+-]?\d{1,3})?")
_STRING = re.compile(r'"([ !#-~]*)"')


def line_tag(line: str) -> str | None:
    """The tag a line begins with, where it begins with one; None otherwise."""
    return line[:5] if _TAG.fullmatch(line[:5]) else None


def parse_line(line: str) -> Command:
    """A client's line (without its CR LF) as a Command; DmeError with the standard's number
    (0001 a bad tag, 0002 no space at position 6, 0007 a character outside printable ASCII, 0008
    a method that does not parse) naming what is wrong and where."""
    bad = next((i for i, c in enumerate(line) if not 32 <= ord(c) <= 126), None)
    if bad is not None:
        raise DmeError("0007", "", f"character {ord(line[bad])} at position {bad + 1}")
    tag = line_tag(line)
    if tag is None or tag in ("00000", SERVER_TAG):
        raise DmeError("0001", "", f"{line[:5]!r}: a tag is 00001-99999 or E0001-E9999")
    if line[5:6] != " ":
        raise DmeError("0002", "", "the tag is followed by one space")
    parser = _Parser(line, 6)
    method = parser.call(top=True)
    parser.space()
    if parser.at != len(line):
        raise DmeError(
            "0008", method.name, f"unexpected {line[parser.at :][:20]!r} after the method"
        )
    return Command(tag, method, line)


class _Parser:
    """A recursive-descent reader of one method call and its arguments."""

    def __init__(self, text: str, at: int):
        self.text, self.at = text, at

    def space(self) -> None:
        while self.at < len(self.text) and self.text[self.at] == " ":
            self.at += 1

    def fail(self, what: str) -> DmeError:
        near = self.text[self.at :][:20]
        return DmeError("0008", "", f"{what} at position {self.at + 1} ({near!r})")

    def call(self, top: bool = False) -> Call:
        self.space()
        m = _NAME.match(self.text, self.at)
        if m is None:
            raise self.fail("expected a method name")
        self.at = m.end()
        self.space()
        if self.text[self.at : self.at + 1] != "(":
            raise self.fail(f"expected '(' after {m.group()}")
        self.at += 1
        args: list[Term] = []
        self.space()
        if self.text[self.at : self.at + 1] == ")":
            self.at += 1
            return Call(m.group(), ())
        while True:
            args.append(self.argument())
            self.space()
            c = self.text[self.at : self.at + 1]
            self.at += 1
            if c == ")":
                return Call(m.group(), tuple(args))
            if c != ",":
                self.at -= 1
                raise self.fail(f"expected ',' or ')' in {m.group()}(…)")

    def argument(self) -> Term:
        self.space()
        c = self.text[self.at : self.at + 1]
        if c == '"':
            m = _STRING.match(self.text, self.at)
            if m is None:
                raise self.fail("an unterminated string")
            self.at = m.end()
            return Text(m.group(1))
        if c and (c.isdigit() or c in "+-."):
            m = _NUMBER.match(self.text, self.at)
            if m is None:
                raise self.fail("a malformed number")
            self.at = m.end()
            return float(m.group())
        m = _NAME.match(self.text, self.at)
        if m is None:
            raise self.fail("expected an argument")
        after = self.at
        self.at = m.end()
        self.space()
        if self.text[self.at : self.at + 1] == "(":
            self.at = after
            return self.call()
        return Name(m.group())


def _quoted(text: str) -> str:
    """Text safe inside a response's quotes: printable ASCII, no double quote."""
    return "".join(c if 32 <= ord(c) <= 126 and c != '"' else "'" for c in text)


def number(value: float) -> str:
    """A number as the server writes it: mm to 0.1 µm, without a trailing run of zeros."""
    text = f"{value:.7f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def text(value: str) -> str:
    return f'"{_quoted(value)}"'


def group(name: str, *values: float | str) -> str:
    """A named group of a data line: X(10.5), IJK(0, 0, 1), Tool.Name("probe")."""
    parts = [number(v) if isinstance(v, float | int) else v for v in values]
    return f"{name}({', '.join(parts)})"
