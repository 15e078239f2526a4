"""The request an LLM gets: the heuristic template, the task's description and its configuration file.

:func:`build_prompt` assembles one :class:`Prompt` (a system message and a user message) for a task. The
configuration file (MuJoCo XML, a MetaWorld or PyFlyt source file, a classic-control env's source) is trimmed to
what matters for the dynamics and the reward before it is capped:

* XML: comments (except the ``===== file =====`` headers that name each file), visual-only elements
  (``texture``, ``material``, ``light``, ``camera``, ``<visual>``), visual-only attributes (``rgba``,
  ``material``, ``texture`` ...), now-empty containers and blank lines are always removed;
* Python: comments and blank lines, then render/close methods, then docstrings are removed, each step only while
  the text is still longer than the cap;
* whatever is still too long loses its middle (the head keeps the model definition, the tail the actuators or the
  reward code), replaced by a visible ``[trimmed N chars]`` marker.

:func:`feedback_message` is what the retry loop sends back when a program fails extraction, the sandbox or the
contract.
"""

from __future__ import annotations

import ast
import hashlib
import io
import re
import tokenize
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np

from qshaping.tasks.base import Task

DEFAULT_MAX_CONFIG_CHARS = 12_000
"""Default cap on the characters of the configuration file shown in the prompt."""

SYSTEM_MESSAGE = (
    "You are an expert in reinforcement learning, control and robotics. You write heuristic programs for "
    "Q-shaping: a Python program that, given observations of a task, returns good (state, action, Q > 0) "
    "and bad (state, action, Q <= 0) triples that guide a TD3 agent's critic early in training. Good actions "
    "are ones a competent controller would take in that state; bad actions are clearly harmful ones. "
    "Follow the template exactly, use only the allowed imports, write complete code without placeholders, "
    "and reply with the whole program in a single ```python code block."
)

Message = Mapping[str, str]
"""One chat message: ``{"role": "system" | "user" | "assistant", "content": str}``."""


@dataclass(frozen=True)
class Prompt:
    """One request for a heuristic program, plus the facts about the task that providers may need.

    ``system`` and ``user`` are the request itself (``sha256`` covers exactly them). The other fields are
    metadata for providers that do not read text (``library`` needs the task id, ``corrupt`` the action bounds
    and ``q_scale``) and for the record.
    """

    system: str
    user: str
    task_id: str = ""
    obs_dim: int = 0
    act_dim: int = 0
    q_scale: float = 0.0
    action_low: tuple[float, ...] = ()
    action_high: tuple[float, ...] = ()
    template_version: str = ""
    config_chars: int = 0
    config_shown_chars: int = 0
    config_trimmed: tuple[str, ...] = field(default_factory=tuple)

    @property
    def sha256(self) -> str:
        """Hex SHA-256 of the system and user messages (the request's identity in caches and records)."""
        h = hashlib.sha256()
        h.update(self.system.encode("utf-8"))
        h.update(b"\x00")
        h.update(self.user.encode("utf-8"))
        return h.hexdigest()

    def messages(self, feedback: Optional[Sequence[Message]] = None) -> list[dict[str, str]]:
        """The chat messages: system, user, then the feedback conversation (assistant/user turns), if any."""
        out = [{"role": "system", "content": self.system}, {"role": "user", "content": self.user}]
        out += [{"role": str(m["role"]), "content": str(m["content"])} for m in (feedback or ())]
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field plus ``sha256``."""
        d = asdict(self)
        d["action_low"] = list(self.action_low)
        d["action_high"] = list(self.action_high)
        d["config_trimmed"] = list(self.config_trimmed)
        d["sha256"] = self.sha256
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Prompt":
        """Rebuild a prompt written by :meth:`to_dict` (``sha256`` is recomputed, not trusted)."""
        names = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("action_low", "action_high", "config_trimmed"):
            if k in kw:
                kw[k] = tuple(kw[k])
        return cls(**kw)


# ----------------------------------------------------------------------------------------------- trimming
@dataclass(frozen=True)
class TrimmedConfig:
    """A configuration file after trimming: the text shown and what was removed (step, chars removed)."""

    text: str
    original_chars: int
    steps: tuple[tuple[str, int], ...]
    kind: str

    @property
    def removed_chars(self) -> int:
        """Characters removed in all (original length minus shown length, marker text not counted)."""
        return sum(n for _, n in self.steps)

    def note(self) -> str:
        """One line saying what was trimmed, for the prompt (empty when nothing was)."""
        if not self.steps:
            return ""
        parts = ", ".join(f"{what} (-{n} chars)" for what, n in self.steps)
        return (f"[trimmed {self.removed_chars} chars of {self.original_chars}: {parts}; only parts that do not "
                f"affect dynamics or reward were dropped, except where a [trimmed N chars] marker cuts the text]")


_XML_HEADER_COMMENT = re.compile(r"^\s*=+.*=+\s*$", re.DOTALL)
_XML_COMMENT = re.compile(r"<!--(.*?)-->", re.DOTALL)
_XML_VISUAL_TAGS = ("texture", "material", "light", "camera", "visual", "skybox")
_XML_VISUAL_ATTRS = ("rgba", "material", "texture", "emission", "specular", "shininess", "reflectance",
                     "texrepeat", "texuniform", "rgb1", "rgb2", "markrgb")
_XML_EMPTY_CONTAINER = re.compile(r"<(asset|default|worldbody|contact|sensor|tendon)\b[^>/]*>\s*</\1>|"
                                  r"<asset\s*/>")
_RENDER_NAME = re.compile(r"^_{0,2}(render\w*|close|get_viewer\w*|viewer_setup)$")


def _blank_lines_removed(text: str) -> str:
    """Trailing whitespace and blank lines removed."""
    return "\n".join(line.rstrip() for line in text.splitlines() if line.strip())


def _xml_visual_removed(text: str) -> str:
    """Non-header comments, visual-only elements and attributes, empty containers and blank lines removed."""
    text = _XML_COMMENT.sub(lambda m: m.group(0) if _XML_HEADER_COMMENT.match(m.group(1)) else "", text)
    for tag in _XML_VISUAL_TAGS:
        text = re.sub(rf"<{tag}\b[^>]*/>", "", text)
        text = re.sub(rf"<{tag}\b[^>]*>.*?</{tag}\s*>", "", text, flags=re.DOTALL)
    attrs = "|".join(_XML_VISUAL_ATTRS)
    text = re.sub(rf"\s+(?:{attrs})\s*=\s*(\"[^\"]*\"|'[^']*')", "", text)
    previous = None
    while previous != text:
        previous, text = text, _XML_EMPTY_CONTAINER.sub("", text)
    text = re.sub(r"[ \t]+(/?>)", r"\1", text)
    return _blank_lines_removed(text)


def _python_comments_removed(text: str) -> str:
    """Comments and blank lines removed (the text must tokenize; otherwise only blank lines go)."""
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(text).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError):
        return _blank_lines_removed(text)
    lines = text.splitlines()
    for tok in reversed(tokens):
        if tok.type == tokenize.COMMENT and not _SECTION_HEADER.match(tok.string):
            row, col = tok.start
            lines[row - 1] = lines[row - 1][:col]
    return _blank_lines_removed("\n".join(lines))


def _line_spans(text: str, want: str) -> list[tuple[int, int]]:
    """1-based inclusive line spans of docstrings (``want="docstrings"``) or render/close methods."""
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return []
    spans: list[tuple[int, int]] = []
    for node in ast.walk(tree):
        if want == "render" and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            if _RENDER_NAME.match(node.name):
                start = min([node.lineno] + [d.lineno for d in node.decorator_list])
                spans.append((start, node.end_lineno or node.lineno))
        elif want == "docstrings" and isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                                        ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str) and len(body) > 1):
                spans.append((body[0].lineno, body[0].end_lineno or body[0].lineno))
    return spans


def _lines_dropped(text: str, spans: Sequence[tuple[int, int]]) -> str:
    """``text`` without the given 1-based inclusive line spans."""
    drop: set[int] = set()
    for a, b in spans:
        drop.update(range(a, b + 1))
    return "\n".join(line for i, line in enumerate(text.splitlines(), 1) if i not in drop)


def _middle_cut(text: str, max_chars: int) -> tuple[str, int]:
    """Keep whole lines from the head (~70% of the budget) and the tail (~30%); mark the cut."""
    lines = text.splitlines()
    head_budget, tail_budget = int(max_chars * 0.7), max_chars - int(max_chars * 0.7)
    head: list[str] = []
    used = 0
    for line in lines:
        if used + len(line) + 1 > head_budget:
            break
        head.append(line)
        used += len(line) + 1
    tail: list[str] = []
    used = 0
    for line in reversed(lines[len(head):]):
        if used + len(line) + 1 > tail_budget:
            break
        tail.insert(0, line)
        used += len(line) + 1
    if not head and not tail:  # one enormous line: cut characters
        kept = text[:head_budget], text[len(text) - tail_budget:]
        removed = len(text) - len(kept[0]) - len(kept[1])
        return f"{kept[0]}\n... [trimmed {removed} chars] ...\n{kept[1]}", removed
    removed = len(text) - sum(len(x) + 1 for x in head + tail)
    return "\n".join(head + [f"... [trimmed {removed} chars] ..."] + tail), max(removed, 0)


_SECTION_HEADER = re.compile(r"^(#\s*=+\s.*\s=+|<!--\s*=+\s.*\s=+\s*-->)\s*$")


def _split_sections(text: str) -> list[str]:
    """Split a configuration text before each ``===== file =====`` header line (one section per file)."""
    sections: list[list[str]] = [[]]
    for line in text.splitlines():
        if _SECTION_HEADER.match(line) and any(x.strip() for x in sections[-1]):
            sections.append([])
        sections[-1].append(line)
    return ["\n".join(lines) for lines in sections]


def config_kind(text: str) -> str:
    """``"xml"``, ``"python"`` or ``"text"``: how one configuration file is trimmed (a header line is skipped)."""
    lines = text.lstrip().splitlines()
    body = "\n".join(lines[1:] if lines and lines[0].startswith("#") and _SECTION_HEADER.match(lines[0]) else lines)
    if body.lstrip().startswith("<"):
        return "xml"
    try:
        ast.parse(text)
    except SyntaxError:
        return "text"
    return "python"


# (what, which kind of section it applies to, whether it runs even when the text is under the cap, function)
_STAGES: tuple[tuple[str, str, bool, Callable[[str], str]], ...] = (
    ("XML comments, visual-only elements/attributes and blank lines", "xml", True, _xml_visual_removed),
    ("blank lines", "text", True, _blank_lines_removed),
    ("Python comments and blank lines", "python", False, _python_comments_removed),
    ("render/close methods", "python", False, lambda t: _lines_dropped(t, _line_spans(t, "render"))),
    ("docstrings", "python", False, lambda t: _lines_dropped(t, _line_spans(t, "docstrings"))),
)


def trim_config(text: str, max_chars: int = DEFAULT_MAX_CONFIG_CHARS) -> TrimmedConfig:
    """Trim a configuration file to what matters, then to at most ``max_chars`` (plus the cut marker).

    The text is split into files at ``===== name =====`` header lines and each is trimmed by its kind.
    Steps that keep everything relevant to the task (visual-only XML, comments, blank lines, render code,
    docstrings) run first; a middle cut marked ``[trimmed N chars]`` is the last resort.
    """
    if max_chars <= 0:
        raise ValueError(f"max_config_chars must be > 0, got {max_chars}")
    sections = _split_sections(text)
    kinds = [config_kind(s) for s in sections]
    steps: list[tuple[str, int]] = []
    for what, kind, always, fn in _STAGES:
        current_len = len("\n".join(sections))
        if kind not in kinds or not (always or current_len > max_chars):
            continue
        sections = [fn(s) if k == kind else s for s, k in zip(sections, kinds)]
        removed = current_len - len("\n".join(sections))
        if removed > 0:
            steps.append((what, removed))
    current = "\n".join(sections)
    if len(current) > max_chars:
        current, removed = _middle_cut(current, max_chars)
        steps.append((f"the middle, marked [trimmed {removed} chars]", removed))
    overall = kinds[0] if len(set(kinds)) == 1 else "mixed"
    return TrimmedConfig(text=current, original_chars=len(text), steps=tuple(steps), kind=overall)


# ----------------------------------------------------------------------------------------------- the prompt
def _fmt(x: float) -> str:
    """A compact number (``2``, ``0.4``, ``-3.14159``, ``inf``)."""
    return f"{float(x):.6g}"


def _bounds_lines(low: np.ndarray, high: np.ndarray) -> list[str]:
    """One line per action component with its native bounds."""
    return [f"  action[{i}] in [{_fmt(lo)}, {_fmt(hi)}]" for i, (lo, hi) in enumerate(zip(low, high))]


def task_section(task: Task, low: np.ndarray, high: np.ndarray) -> str:
    """The task's description plus its q_scale and native action bounds, as the prompt states them."""
    lines = [task.description().rstrip(), "",
             f"q_scale (magnitude of a discounted return, gamma = 0.99): {_fmt(task.q_scale)}. "
             f"Every |Q| you return must be at most 10 * q_scale = {_fmt(10 * task.q_scale)}.",
             "", "Native action bounds (every action you return must lie inside them):"]
    lines += _bounds_lines(low, high)
    return "\n".join(lines)


def _fenced(text: str, lang: str) -> str:
    """``text`` in a fenced block that its own backticks cannot close."""
    fence = "```"
    while fence in text:
        fence += "`"
    return f"{fence}{lang}\n{text.rstrip()}\n{fence}"


def _template_block(template: str) -> str:
    """The rendered template, fenced as Python unless it already carries its own code fences."""
    return template.strip() if "```" in template else _fenced(template, "python")


def rules_section(task: Task) -> str:
    """The five rules a program is checked against (``docs/heuristic-template.md``), with the task's numbers."""
    return "\n".join([
        f"1. Template adherence: module-level TASK = \"{task.id}\", OBS_DIM, ACT_DIM and a function "
        "heuristic(states, rng) returning a dict with exactly the six keys of the template.",
        f"2. Correct Q values: every good_q > 0, every bad_q <= 0, all finite, |Q| <= {_fmt(10 * task.q_scale)}; "
        "at least one good triple.",
        f"3. Correct dimensions: OBS_DIM = {task.obs_dim}, ACT_DIM = {task.act_dim}, every array shaped as in the "
        "template, every action inside the native action bounds.",
        "4. Completeness: no `...` or `pass` bodies, no TODO/FIXME/placeholder text (also replace "
        "\"<who or what wrote this program>\" in the docstring).",
        "5. Bug-free: it runs to completion in a sandbox within a few seconds and about 1 GB of memory, imports "
        "only numpy, math, random, itertools, functools, collections, dataclasses, typing, uses no file, "
        "network or process access and no attribute names that start with \"_\", and returns at most 100,000 "
        "triples in all.",
    ])


def build_prompt(task: Task, max_config_chars: int = DEFAULT_MAX_CONFIG_CHARS) -> Prompt:
    """The full request for ``task``: template, description (q_scale, action bounds) and trimmed config file."""
    from qshaping.heuristics.template import TEMPLATE_VERSION, render_template

    low, high = (np.asarray(b, dtype=np.float64) for b in task.action_bounds())
    trimmed = trim_config(task.config_source(), max_config_chars)
    lang = {"xml": "xml", "python": "python"}.get(trimmed.kind, "")
    config_header = "## The task's configuration file"
    if trimmed.steps:
        config_header += "\n" + trimmed.note()
    user = "\n\n".join([
        f"Write a heuristic program for the task {task.id}.",
        "## Task description\n" + task_section(task, low, high),
        "## Program template (fill it in; keep the constants, the function name and its signature)\n"
        + _template_block(render_template(task)),
        "## Rules the program is checked against\n" + rules_section(task),
        config_header + "\n" + _fenced(trimmed.text, lang),
        "## Your answer\n"
        f"Reply with the complete program for {task.id} in one ```python code block: module-level TASK, "
        f"OBS_DIM = {task.obs_dim}, ACT_DIM = {task.act_dim}, and heuristic(states, rng) returning the six "
        "arrays, every good_q > 0, every bad_q <= 0, actions inside the native bounds above.",
    ])
    return Prompt(
        system=SYSTEM_MESSAGE, user=user, task_id=task.id, obs_dim=int(task.obs_dim), act_dim=int(task.act_dim),
        q_scale=float(task.q_scale), action_low=tuple(float(x) for x in low),
        action_high=tuple(float(x) for x in high), template_version=str(TEMPLATE_VERSION),
        config_chars=trimmed.original_chars, config_shown_chars=len(trimmed.text),
        config_trimmed=tuple(f"{what}: -{n}" for what, n in trimmed.steps),
    )


def feedback_message(code: Optional[str], error_text: str) -> str:
    """The retry loop's message to the model: what failed and the program it refers to (if code was found)."""
    error_text = error_text.strip() or "(no error text)"
    if not code:
        return ("Your reply did not contain a Python program I could extract:\n"
                f"{error_text}\n\n"
                "Reply with the complete heuristic program in one ```python code block, following the template.")
    return ("Your program failed the checks:\n"
            f"{error_text}\n\n"
            "This is the program that failed:\n"
            f"{_fenced(code, 'python')}\n\n"
            "Fix every problem listed above and reply with the complete corrected program in one ```python "
            "code block (not a diff).")


__all__ = ["DEFAULT_MAX_CONFIG_CHARS", "SYSTEM_MESSAGE", "Message", "Prompt", "TrimmedConfig", "build_prompt",
           "config_kind", "feedback_message", "rules_section", "task_section", "trim_config"]
