"""``qshaping heuristics prompt | generate | check | evaluate``: the heuristic programs from the command line.

* ``prompt --task T``: print the full request an LLM gets.
* ``generate --task T --heuristic SPEC [--samples K] [--retries R] [--out DIR]``: obtain programs (with feedback
  retries), record everything in DIR (default ``runs/heuristics/<task>-<spec>-<time>``), print the outcome.
* ``check PATH --task T [--unsafe-no-os-sandbox]``: the isolation in force, then the contract report of a
  program file (exit status 1 when it fails, 2 when bubblewrap is missing - the message says what to install).
* ``evaluate --provider SPEC --task T --samples 10 [--out DIR]``: the paper's Table 1 for one provider.

States come from :func:`~qshaping.heuristics.pipeline.sample_states` (a short seeded random rollout). Exit
status: 0 success, 1 a program failed (or none passed), 2 a user error (unknown task, bad spec, missing file,
auth or network problem), printed as one ``error:`` line.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from qshaping.heuristics.pipeline import (HeuristicsNotObtained, HeuristicsResult, evaluate_provider,
                                          format_table, obtain_heuristics, sample_states)
from qshaping.heuristics.prompt import DEFAULT_MAX_CONFIG_CHARS, build_prompt
from qshaping.heuristics.providers import SPEC_HELP, Provider, ProviderError, parse_provider_spec
from qshaping.heuristics.providers.base import code_from_source
from qshaping.tasks.base import TaskError

__all__ = ["add_unsafe_option", "apply_unsafe_flag", "main_for_tests", "provider_from_args", "register",
           "sample_states"]

Command = Callable[[argparse.Namespace], int]


def _user_errors(fn: Command) -> Command:
    """Print fixable errors as one ``error:`` line and return 2 instead of raising."""

    @functools.wraps(fn)
    def wrapper(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except (ProviderError, TaskError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return wrapper


def _task(args: argparse.Namespace) -> Any:
    """The task named by ``--task``."""
    from qshaping.tasks import get_task

    return get_task(args.task)


def provider_from_args(spec: str, args: argparse.Namespace) -> Provider:
    """The provider for ``spec`` with the LLM flags of ``args`` applied."""
    return parse_provider_spec(spec, base_url=args.base_url, model=args.model, api_key=args.api_key,
                               temperature=args.temperature, timeout=args.timeout, max_tokens=args.max_tokens,
                               cache_dir=args.cache_dir, use_cache=not args.no_cache)


def _slug(text: str) -> str:
    """A file-name-safe version of ``text``."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).strip("_")[:80] or "x"


# ----------------------------------------------------------------------------------------------- commands
@_user_errors
def cmd_prompt(args: argparse.Namespace) -> int:
    """Print the prompt (system and user messages), or its JSON with ``--json``."""
    prompt = build_prompt(_task(args), args.max_config_chars)
    if args.json:
        print(json.dumps(prompt.to_dict(), indent=2, ensure_ascii=False))
    else:
        print(f"=== system ===\n{prompt.system}\n\n=== user ===\n{prompt.user}")
        print(f"\n=== sha256 {prompt.sha256}; {len(prompt.system) + len(prompt.user)} chars ===")
    return 0


def _print_result(result: HeuristicsResult) -> None:
    """Every attempt's outcome, the accepted programs and the token usage."""
    for a in result.attempts:
        note = " (cached)" if a.generation.cached else ""
        first = (a.error or "").strip().splitlines()
        print(f"  sample {a.index} attempt {a.attempt}{note}: {a.stage}" + (f": {first[0]}" if first else ""))
    best = result.best
    print(f"{len(result.accepted)} program(s) passed; best: sample {best.index} attempt {best.attempt} "
          f"({best.heuristic_set.n_good} good, {best.heuristic_set.n_bad} bad triples)")
    u, net = result.usage, result.network_usage
    print(f"tokens: {u['prompt_tokens']} prompt + {u['completion_tokens']} completion "
          f"({net['total_tokens']} of {u['total_tokens']} over the network in this run)")
    if result.record_dir is not None:
        print(f"recorded in {result.record_dir} (best program: {result.record_dir / 'best.py'}; rerun offline "
              f"with --heuristic replay:{result.record_dir})")


@_user_errors
def cmd_generate(args: argparse.Namespace) -> int:
    """Obtain heuristic programs with feedback retries and record them."""
    task = _task(args)
    out = Path(args.out) if args.out else Path("runs") / "heuristics" / (
        f"{_slug(task.id)}-{_slug(args.heuristic)}-{datetime.now().strftime('%Y%m%d-%H%M%S')}")
    states = sample_states(task, args.states, args.seed)
    with provider_from_args(args.heuristic, args) as provider:
        try:
            result = obtain_heuristics(provider, task, states, samples=args.samples, retries=args.retries,
                                       seed=args.seed, record_dir=out, max_config_chars=args.max_config_chars)
        except HeuristicsNotObtained as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
    _print_result(result)
    return 0


def apply_unsafe_flag(args: argparse.Namespace) -> None:
    """``--unsafe-no-os-sandbox``: run programs without bubblewrap for the rest of this process (it sets
    ``QSHAPING_UNSAFE_NO_OS_SANDBOX=1``, which every sandboxed run reads, and warns on stderr)."""
    from qshaping.heuristics.sandbox import UNSAFE_ENV

    if getattr(args, "unsafe_no_os_sandbox", False):
        os.environ[UNSAFE_ENV] = "1"
        print("warning: --unsafe-no-os-sandbox: heuristic programs run WITHOUT the OS sandbox (no namespaces, no "
              "minimal root); a program that gets past the Python guards can read what this user can read",
              file=sys.stderr)


def add_unsafe_option(p: argparse.ArgumentParser) -> None:
    """The ``--unsafe-no-os-sandbox`` flag (see :func:`apply_unsafe_flag`)."""
    p.add_argument("--unsafe-no-os-sandbox", action="store_true",
                   help="run untrusted programs without bubblewrap (namespaces, minimal read-only root); the "
                        "system-call allow-list, rlimits and Python guards still apply. Only where bubblewrap "
                        "cannot be installed, on a machine you can afford to lose")


@_user_errors
def cmd_check(args: argparse.Namespace) -> int:
    """Print the isolation in force and the contract report of a program file; exit 1 when it fails, 2 when
    the OS sandbox is unavailable (with what to install)."""
    from qshaping.heuristics.contract import check_program
    from qshaping.heuristics.sandbox import describe_isolation, isolation_info

    apply_unsafe_flag(args)
    task = _task(args)
    info = isolation_info()
    if not info["available"]:
        print(f"error: {info['problem']}", file=sys.stderr)
        return 2
    path = Path(args.path)
    if not path.is_file():
        raise FileNotFoundError(f"no such heuristic program file: {path}")
    code, why = code_from_source(path.read_text(encoding="utf-8"))
    if code is None:
        print(f"error: {path}: {why}", file=sys.stderr)
        return 1
    report = check_program(code, task, sample_states(task, args.states, args.seed), seed=args.seed)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(describe_isolation(info))
        print(report.format())
    return 0 if report.passed else 1


@_user_errors
def cmd_evaluate(args: argparse.Namespace) -> int:
    """Table 1 for one provider and task; printed, and saved with ``--out``."""
    task = _task(args)
    with provider_from_args(args.provider, args) as provider:
        results = evaluate_provider(provider, task, args.samples, n_states=args.states, seed=args.seed,
                                    max_config_chars=args.max_config_chars, out_dir=args.out)
    print(format_table(results))
    if args.out:
        print(f"saved {Path(args.out) / 'evaluation.json'} and {Path(args.out) / 'table.md'}")
    return 0


# ----------------------------------------------------------------------------------------------- parser
def _count(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def _add_task_options(p: argparse.ArgumentParser, states: int = 256) -> None:
    """``--task``, ``--seed``, ``--states`` and ``--max-config-chars``."""
    p.add_argument("--task", required=True, help="task id (`qshaping tasks` lists them)")
    p.add_argument("--seed", type=int, default=0, help="seed of the state rollout and of the program's rng")
    p.add_argument("--states", type=_count(1), default=states, help="states from a seeded random rollout")
    p.add_argument("--max-config-chars", type=_count(1), default=DEFAULT_MAX_CONFIG_CHARS, metavar="N",
                   help="cap on the configuration file's characters in the prompt")


def add_llm_options(p: argparse.ArgumentParser) -> None:
    """The flags of OpenAI-compatible providers (each falls back to its environment variable)."""
    g = p.add_argument_group("LLM options (openai and local providers)")
    g.add_argument("--base-url", default=None, help="OpenAI-compatible endpoint ending in /v1 (OPENAI_BASE_URL)")
    g.add_argument("--model", default=None, help="model name when the spec has none (QSHAPING_LLM_MODEL)")
    g.add_argument("--api-key", default=None, help="API key (OPENAI_API_KEY)")
    g.add_argument("--temperature", type=float, default=None, help="sampling temperature "
                                                                   "(QSHAPING_LLM_TEMPERATURE, default 0.7)")
    g.add_argument("--timeout", type=float, default=None, help="seconds per request (QSHAPING_LLM_TIMEOUT)")
    g.add_argument("--max-tokens", type=_count(1), default=None,
                   help="completion token limit (QSHAPING_LLM_MAX_TOKENS)")
    g.add_argument("--cache-dir", default=None, help="reply cache folder (QSHAPING_CACHE_DIR, default "
                                                     "~/.cache/qshaping/llm)")
    g.add_argument("--no-cache", action="store_true", help="neither read nor write the reply cache")


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]",
             extra: Sequence[Callable[[Any], None]] = ()) -> argparse.ArgumentParser:
    """Add ``heuristics`` and its sub-commands to a parser's subparsers; each sets ``fn`` (returns an exit code).

    ``extra`` are callables that add more sub-commands to ``heuristics`` (the CLI adds ``verify`` and
    ``refine``, which train agents and so live above this layer)."""
    parser = subparsers.add_parser("heuristics", help="write, check and evaluate heuristic programs",
                                   description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="heuristics_command", required=True)

    p = sub.add_parser("prompt", help="print the full prompt for a task")
    _add_task_options(p)
    p.add_argument("--json", action="store_true", help="print the prompt as JSON")
    p.set_defaults(fn=cmd_prompt)

    p = sub.add_parser("generate", help="obtain heuristic programs from a provider (with feedback retries)")
    _add_task_options(p)
    p.add_argument("--heuristic", default="library", help=f"provider spec: {SPEC_HELP}")
    p.add_argument("--samples", type=_count(1), default=1, help="programs to ask for")
    p.add_argument("--retries", type=_count(0), default=2, help="feedback rounds for a failing program")
    p.add_argument("--out", default=None, help="record folder (default runs/heuristics/<task>-<spec>-<time>)")
    add_llm_options(p)
    p.set_defaults(fn=cmd_generate)

    p = sub.add_parser("check", help="check a heuristic program file against the contract")
    p.add_argument("path", help="the program (.py)")
    _add_task_options(p)
    p.add_argument("--json", action="store_true", help="print the report as JSON (its 'isolation' field says "
                                                       "which isolation ran)")
    add_unsafe_option(p)
    p.set_defaults(fn=cmd_check)

    p = sub.add_parser("evaluate", help="Table 1: %% of samples passing each check, for one provider")
    _add_task_options(p)
    p.add_argument("--provider", required=True, help=f"provider spec: {SPEC_HELP}")
    p.add_argument("--samples", type=_count(1), default=10, help="samples of the same prompt")
    p.add_argument("--out", default=None, help="folder for evaluation.json and table.md")
    add_llm_options(p)
    p.set_defaults(fn=cmd_evaluate)
    for add in extra:
        add(sub)
    return parser


def main_for_tests(argv: Sequence[str]) -> int:
    """Run ``qshaping heuristics ARGV...`` with a bare parser (for tests); returns the exit status."""
    parser = argparse.ArgumentParser(prog="qshaping")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["heuristics", *argv])
    return int(args.fn(args) or 0)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m qshaping.heuristics.commands ...`` (the same as ``qshaping heuristics ...``)."""
    return main_for_tests(list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
