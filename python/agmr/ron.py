"""A reader for the RON metadata strings our safetensors files carry.

Only the subset that `ron::to_string` writes for our configs: structs
``(a:1,b:[2,3])`` (read as dicts), lists, tuples (lists), ``Some(x)`` (x),
``None``, booleans, numbers, strings, maps ``{k: v}`` (dicts), unit enum
variants (their name as a string) and struct or tuple variants ``Name(..)``
(``{"Name": ..}``).
Numbers keep their text's precision: a float is read as a Python float
(f64), so an f32 field must be narrowed with ``numpy.float32`` by the caller.
"""

import re

__all__ = ["RonError", "loads"]


class RonError(ValueError):
    """The text is not RON of the subset above."""


_NUMBER = re.compile(r"[-+]?(?:inf|NaN|(?:\d[\d_]*)?(?:\.\d[\d_]*)?(?:[eE][-+]?\d+)?)")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_ESCAPES = {'"': '"', "\\": "\\", "n": "\n", "t": "\t", "r": "\r", "0": "\0"}


def loads(text: str):
    """The value of the RON text ``text``."""
    p = _Parser(text)
    v = p.value()
    p.ws()
    if p.i != len(text):
        p.fail("trailing text")
    return v


class _Parser:
    def __init__(self, text: str):
        self.s = text
        self.i = 0

    def fail(self, what: str):
        raise RonError(f"{what} at offset {self.i}: {self.s[self.i:self.i + 30]!r}")

    def ws(self):
        while self.i < len(self.s):
            if self.s[self.i].isspace():
                self.i += 1
            elif self.s.startswith("//", self.i):
                end = self.s.find("\n", self.i)
                self.i = len(self.s) if end < 0 else end
            else:
                break

    def peek(self) -> str:
        self.ws()
        return self.s[self.i] if self.i < len(self.s) else ""

    def expect(self, c: str):
        if self.peek() != c:
            self.fail(f"expected {c!r}")
        self.i += 1

    def value(self):
        c = self.peek()
        if c == "(":
            return self.paren()
        if c == "[":
            return self.seq("[", "]")
        if c == "{":
            return self.map()
        if c == '"':
            return self.string()
        m = _IDENT.match(self.s, self.i)
        if m and m.group() not in ("inf", "NaN"):
            self.i = m.end()
            name = m.group()
            if name in ("true", "false"):
                return name == "true"
            if name == "None":
                return None
            if self.peek() == "(":
                if name == "Some":
                    self.i += 1
                    v = self.value()
                    self.expect(")")
                    return v
                return {name: self.paren()}
            return name
        return self.number()

    def number(self):
        m = _NUMBER.match(self.s, self.i)
        text = m.group() if m else ""
        if not text.strip("+-"):
            self.fail("expected a value")
        self.i = m.end()
        t = text.replace("_", "")
        if re.fullmatch(r"[-+]?\d+", t):
            return int(t)
        return float(t)

    def string(self) -> str:
        self.i += 1
        out = []
        while self.i < len(self.s):
            c = self.s[self.i]
            if c == '"':
                self.i += 1
                return "".join(out)
            if c == "\\":
                e = self.s[self.i + 1:self.i + 2]
                if e == "u":
                    end = self.s.find("}", self.i)
                    if not self.s.startswith("u{", self.i + 1) or end < 0:
                        self.fail("bad \\u escape")
                    out.append(chr(int(self.s[self.i + 3:end], 16)))
                    self.i = end + 1
                    continue
                if e not in _ESCAPES:
                    self.fail("unknown escape")
                out.append(_ESCAPES[e])
                self.i += 2
                continue
            out.append(c)
            self.i += 1
        self.fail("unterminated string")

    def seq(self, open_: str, close: str) -> list:
        self.expect(open_)
        items = []
        while self.peek() != close:
            items.append(self.value())
            if self.peek() == ",":
                self.i += 1
            elif self.peek() != close:
                self.fail(f"expected ',' or {close!r}")
        self.i += 1
        return items

    def map(self) -> dict:
        """A map ``{k: v, ..}`` (assets/paper-results.ron's tables)."""
        self.expect("{")
        out = {}
        while self.peek() != "}":
            k = self.value()
            if isinstance(k, (dict, list)):
                self.fail("a map key must be a string, number or name")
            self.expect(":")
            out[k] = self.value()
            if self.peek() == ",":
                self.i += 1
            elif self.peek() != "}":
                self.fail("expected ',' or '}'")
        self.i += 1
        return out

    def paren(self):
        """A struct ``(k:v,..)`` as a dict, or a tuple ``(v,..)`` as a list."""
        start = self.i
        self.expect("(")
        self.ws()
        m = _IDENT.match(self.s, self.i)
        if not (m and self.s[m.end():].lstrip().startswith(":")):
            self.i = start
            return self.seq("(", ")")
        fields = {}
        while self.peek() != ")":
            m = _IDENT.match(self.s, self.i)
            if not m:
                self.fail("expected a field name")
            self.i = m.end()
            self.expect(":")
            fields[m.group()] = self.value()
            if self.peek() == ",":
                self.i += 1
            elif self.peek() != ")":
                self.fail("expected ',' or ')'")
        self.i += 1
        return fields
