"""Folding py-spy's collapsed stacks (``--format raw``) into per-function and per-stage
shares: the stack grammar, the stage buckets and their rules, and what counts as waiting.
Part of ``benchmarks/profile_frame.py``; pure functions on text."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

OTHER = "other Python / native"
TOP_N = 15


@dataclass(frozen=True)
class StackFrame:
    """One frame of a collapsed stack: ``func (file.py:12)`` (Python) or ``func (lib.so)``."""

    func: str
    where: str  # the Python file without its line number, or the shared library
    python: bool

    @property
    def key(self) -> str:
        return f"{self.func} ({self.where})"


_FRAME = re.compile(r"^(?P<func>.*?) \((?P<where>[^()]*)\)$")
_LINENO = re.compile(r":\d+$")
_ADDRESS = re.compile(r"^0x[0-9a-fA-F]+$")


def parse_frame(text: str) -> StackFrame:
    m = _FRAME.match(text.strip())
    if m is None:  # a frame py-spy could not name: keep the text
        return StackFrame(text.strip(), "?", False)
    func, where = m.group("func"), m.group("where")
    where = _LINENO.sub("", where)
    # a Python file, or code with no file: <string>, <frozen abc>
    python = where.endswith((".py", ".pyw")) or where.startswith("<")
    if _ADDRESS.match(func):  # an unnamed native address: one entry per library
        func = "?"
    return StackFrame(func, where, python)


def parse_collapsed(text: str) -> list[tuple[tuple[StackFrame, ...], int]]:
    """``py-spy record --format raw`` (Brendan Gregg's collapsed stacks: root first, frames
    joined by ``;``, then a space and a count) as (frames root first, count)."""
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        out.append((tuple(parse_frame(f) for f in stack.split(";") if f), int(count)))
    return out


@dataclass(frozen=True)
class Rule:
    """A frame belongs to ``bucket`` when ``where`` (and ``func``, if given) match.
    ``leaf_only`` rules (event loops, thread pools, the batching queue: machinery that sits at
    the root of every stack) count only at the innermost Python frame of a sample, or in the
    native frames below it; the others count at any depth."""

    bucket: str
    where: str
    func: str | None = None
    leaf_only: bool = False

    def matches(self, f: StackFrame) -> bool:
        if not re.search(self.where, f.where):
            return False
        return self.func is None or re.fullmatch(self.func, f.func) is not None


ONNX = "onnxruntime run"
DECODE = "image decode (cv2.imdecode, PIL)"
CROP = "letterbox + crop (cv2.resize, cv2.warpAffine)"
GEOMETRY = "PnP-RANSAC + geometry (service/geometry)"
JSON = "JSON + pydantic"
HTTP = "HTTP server (uvicorn, starlette, multipart)"
ASYNC = "asyncio + batching worker"
BUCKETS = (ONNX, DECODE, CROP, GEOMETRY, JSON, HTTP, ASYNC, OTHER)

# in order: the first rule that matches a frame names its bucket (the innermost such frame of a
# sample decides); "where" is a regex on the file (or library) py-spy prints
RULES: tuple[Rule, ...] = (
    Rule(ONNX, r"onnxruntime"),
    Rule(DECODE, r"(^|/)PIL/|libjpeg|libpng|libturbojpeg|libopenjp|libwebp"),
    Rule(DECODE, r"service/io/images\.py$"),
    Rule(DECODE, r"service/pipeline/query\.py$", r"decode_frame"),
    Rule(CROP, r"service/pipeline/preprocess\.py$"),
    Rule(CROP, r"service/kinds/crop\.py$"),
    Rule(CROP, r"service/pipeline/runner\.py$", r"crops|detector_job"),
    Rule(GEOMETRY, r"service/geometry/"),
    Rule(GEOMETRY, r"service/kinds/solve\.py$"),
    Rule(GEOMETRY, r"service/pipeline/runner\.py$", r"solve_all|_estimate"),
    Rule(GEOMETRY, r"service/pipeline/refine\.py$"),
    Rule(JSON, r"(^|/)(json|pydantic|pydantic_core|orjson|ujson)(/|\.|_)"),
    Rule(JSON, r"fastapi/encoders\.py$|service/api/schemas\.py$"),
    Rule(JSON, r"service/api/routes\.py$", r"_pose_out"),
    # the HTTP machinery's own code: leaf-only, or it would claim all the pipeline code that
    # its coroutines await
    Rule(
        HTTP,
        r"(^|/)(uvicorn|starlette|fastapi|multipart|python_multipart|h11|httptools|email)/",
        leaf_only=True,
    ),
    Rule(HTTP, r"service/api/(requests|middleware|connections)\.py$", leaf_only=True),
    Rule(HTTP, r"httptools|_multipart", leaf_only=True),
    Rule(ASYNC, r"service/batching/", leaf_only=True),
    Rule(
        ASYNC,
        r"(^|/)(asyncio|concurrent|uvloop|selectors|threading|queue)(/|\.py$)",
        leaf_only=True,
    ),
    Rule(ASYNC, r"_asyncio|uvloop|selectors|libuv", leaf_only=True),
)


# a thread that waits rather than runs: py-spy's own idle detection does not work in every
# container (nor with --native), so the waits are recognised here, in a sample's innermost frames
IDLE_NATIVE = re.compile(
    r"epoll_wait|epoll_pwait|e?poll|ppoll|p?select6?|PyThread_acquire_lock_timed|"
    r"pthread_cond_(timed|clock)?wait|sem_(timed|clock)?wait|(clock_)?nanosleep|accept4?|"
    r"__futex\w*|futex_\w*|do_futex_wait\w*|__GI___\w*poll|uv__io_poll"
)
IDLE_PYTHON: tuple[tuple[str, str], ...] = (  # (file regex, function regex) of the leaf frame
    (r"(^|/)selectors\.py$", r"\w*Selector\.select"),
    (r"(^|/)threading\.py$", r"Condition\.wait|Event\.wait|Thread\.join|\w*_wait_for_tstate_lock"),
    (r"(^|/)concurrent/futures/thread\.py$", r"_worker"),  # between work items: queue.get()
    (r"(^|/)queue\.py$", r"\w*Queue\.get"),
    (r"profile_frame\.py$", r".*wait_for_eof"),  # this script's own stdin watcher
)
# without native frames, an event loop written in C (uvloop) waits in epoll "under" the Python
# frame that started it: a bare leaf in asyncio.run is such a loop (with --native, epoll_wait
# or the loop's native code below it decides)
IDLE_PYTHON_BARE: tuple[tuple[str, str], ...] = ((r"(^|/)asyncio/runners\.py$", r"Runner\.run"),)
IDLE = "idle"


def _leaf_region(stack: Sequence[StackFrame]) -> list[StackFrame]:
    """The innermost Python frame and the native frames below it (innermost first)."""
    out = []
    for f in reversed(stack):
        out.append(f)
        if f.python:
            break
    return out


def _named(f: StackFrame, pairs: Sequence[tuple[str, str]]) -> bool:
    return any(re.search(w, f.where) and re.fullmatch(fn, f.func) for w, fn in pairs)


def state_of(stack: Sequence[StackFrame]) -> str | None:
    """``IDLE`` for a thread that waits (on a lock, a queue, epoll, a sleep), None for one that
    runs or is ready to (the samples cannot tell a thread on a core from one waiting for a
    core, or for the GIL: see ``--gil-seconds``)."""
    region = _leaf_region(stack)
    if len(region) == 1 and region[0].python and _named(region[0], IDLE_PYTHON_BARE):
        return IDLE
    for f in region:
        if f.python:
            if _named(f, IDLE_PYTHON):
                return IDLE
        elif IDLE_NATIVE.fullmatch(f.func):
            return IDLE
    return None


def classify(stack: Sequence[StackFrame], rules: Sequence[Rule] = RULES) -> str:
    """The bucket of one sample: its innermost frame that a rule matches."""
    leaf_region = True  # the native frames below the innermost Python frame, and that frame
    for f in reversed(stack):
        for rule in rules:
            if rule.leaf_only and not leaf_region:
                continue
            if rule.matches(f):
                return rule.bucket
        if f.python:
            leaf_region = False
    return OTHER


def buckets_of(stack: Sequence[StackFrame], rules: Sequence[Rule] = RULES) -> set[str]:
    """Every bucket some frame of the sample belongs to (for the inclusive shares)."""
    found: set[str] = set()
    leaf_region = True
    for f in reversed(stack):
        for rule in rules:
            if (not rule.leaf_only or leaf_region) and rule.matches(f):
                found.add(rule.bucket)
                break
        if f.python:
            leaf_region = False
    return found or {OTHER}


@dataclass
class Folded:
    """Sample counts of the threads not waiting (``samples``): per bucket (self: the sample's
    bucket; inclusive: any of its frames) and per function (self: the innermost frame;
    inclusive: anywhere in the stack, once); ``idle`` counts the waiting ones."""

    samples: int = 0
    idle: int = 0
    bucket_self: Counter[str] = field(default_factory=Counter)
    bucket_incl: Counter[str] = field(default_factory=Counter)
    func_self: Counter[str] = field(default_factory=Counter)
    func_incl: Counter[str] = field(default_factory=Counter)
    func_buckets: dict[str, Counter[str]] = field(default_factory=dict)

    def share(self, counter: Counter[str], key: str) -> float:
        return 100.0 * counter[key] / self.samples if self.samples else 0.0

    def bucket_table(self) -> list[dict[str, Any]]:
        return [
            {
                "bucket": b,
                "self_pct": round(self.share(self.bucket_self, b), 2),
                "incl_pct": round(self.share(self.bucket_incl, b), 2),
            }
            for b in BUCKETS
        ]

    def bucket_of(self, func: str) -> str:
        """The bucket most of a function's self samples went to (one library, for instance
        ``? (libc.so.6)``, serves several)."""
        seen = self.func_buckets.get(func)
        return seen.most_common(1)[0][0] if seen else OTHER

    def top_functions(self, n: int = TOP_N) -> list[dict[str, Any]]:
        return [
            {
                "function": k,
                "self_pct": round(self.share(self.func_self, k), 2),
                "incl_pct": round(self.share(self.func_incl, k), 2),
                "bucket": self.bucket_of(k),
            }
            for k, _ in self.func_self.most_common(n)
        ]


def fold(
    stacks: Iterable[tuple[Sequence[StackFrame], int]],
    rules: Sequence[Rule] = RULES,
    *,
    drop_idle: bool = True,
) -> Folded:
    """Count the samples; with ``drop_idle`` those of waiting threads go to ``idle`` only
    (a ``--gil`` recording keeps them all: a thread that holds the GIL is not idle)."""
    out = Folded()
    for stack, n in stacks:
        if not stack:
            continue
        if drop_idle and state_of(stack) == IDLE:
            out.idle += n
            continue
        bucket = classify(stack, rules)
        out.samples += n
        out.bucket_self[bucket] += n
        for b in buckets_of(stack, rules):
            out.bucket_incl[b] += n
        leaf = stack[-1]
        out.func_self[leaf.key] += n
        out.func_buckets.setdefault(leaf.key, Counter())[bucket] += n
        for key in {f.key for f in stack}:
            out.func_incl[key] += n
    return out


def fold_text(text: str, *, drop_idle: bool = True) -> Folded:
    return fold(parse_collapsed(text), drop_idle=drop_idle)
