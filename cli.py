"""The command line every entry point shares: bad input is one `error:` line and exit status 2.

Nothing here is the paper's method, and a student may skip it. It is what train.py, evaluate.py,
the baselines and the research commands do alike with what a user types:

    Parser            argparse with whole flag names only (no --proto for --proto-dim) and an
                      error that is one line, `error: <why>`, with no usage block before it
    InputError, fail  bad input found past the flags (a run folder, a checkpoint, a file)
    entry_point       main(argv) as a script: an InputError (or OSError) is its one line and exit
                      status 2; Ctrl-C is one line and exit status 130
    option            a Config dataclass field with its help and the values it may take
    validate          a Config's __post_init__: every field's type and range, then the checks
                      between fields (ConfigError names the first that fails)
    number            an argparse type that applies the same range check to a plain flag
    check_folder      a folder flag (--out, --results) checked before any work
    add_config_flags  one --kebab-case flag per field of a Config

A range is written as an interval, "[0, 1]", "(0, inf)", "[1, 5]": a float must be finite and
inside it, an int inside it. Imports nothing from the project.
"""
import argparse
import dataclasses
import functools
import math
import os
import re
import sys

SEEDS = f"[0, {2 ** 32 - 1}]"     # what every seeded generator here takes (NumPy's np.random.seed)


# --- one line for bad input ------------------------------------------------------------------------
class InputError(SystemExit):
    """Bad input: `reason` says what and where in one line. A SystemExit, so it never shows as a
    traceback; an entry_point prints `error: <reason>` and exits 2 (uncaught, Python prints the
    same line and exits 1)."""

    def __init__(self, reason):
        super().__init__(f"error: {reason}")
        self.reason = reason

    def __reduce__(self):                  # so it crosses process pools as it was raised
        return type(self), (self.reason,)


def fail(reason):
    raise InputError(reason)


class Parser(argparse.ArgumentParser):
    """argparse without prefix matching (allow_abbrev=False: `--proto 8` is not `--proto-dim 8`),
    whose errors are an InputError: one line, no usage block (`-h` shows the usage)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise InputError(message)


def entry_point(main):
    """`main(..., argv=None)` as a command: an InputError, or an OSError (a full disk, a file
    that cannot be written), ends it with one line on stderr and exit status 2; Ctrl-C with one
    line and exit status 130 (a run that keeps a checkpoint says so itself first). Any other
    exception is a bug and keeps its traceback."""
    @functools.wraps(main)
    def run(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except InputError as e:
            print(e.code, file=sys.stderr)
            raise SystemExit(2) from None
        except OSError as e:          # a full disk, a folder that went away: the system's one line
            print(f"error: {e.strerror or e}{': ' + str(e.filename) if e.filename else ''}", file=sys.stderr)
            raise SystemExit(2) from None
        except KeyboardInterrupt:
            print("\ninterrupted", file=sys.stderr)
            raise SystemExit(130) from None
    return run


# --- the values a setting may take -----------------------------------------------------------------
INTERVAL = re.compile(r"^([\[(])\s*(\S+)\s*,\s*(\S+)\s*([\])])$")


def interval(spec):
    """"(0, 1]" -> (0.0, 1.0, False, True): the bounds and whether each is included."""
    match = INTERVAL.match(spec)
    if not match:
        raise ValueError(f"not an interval: {spec!r}")
    opening, low, high, closing = match.groups()
    return float(low), float(high), opening == "[", closing == "]"


def describe(spec):
    """An interval as the words of an error: ">= 1", "> 0", "in [0, 1]"."""
    low, high, low_in, _ = interval(spec)
    if high == math.inf and low > -math.inf:
        return f"{'>=' if low_in else '>'} {low:g}"
    return f"in {spec}"


KINDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def problem(value, kind, within=None, choices=None):
    """Why `value` cannot be a setting of type `kind` (in the interval `within`, one of
    `choices`), or None if it can. An int is a float too; a bool is no number."""
    if isinstance(value, bool) != (kind is bool) or not isinstance(value, (int, float) if kind is float else kind):
        return f"must be {KINDS[kind]}, got {value!r}"
    if kind is float and not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    if within is not None:
        low, high, low_in, high_in = interval(within)
        if not ((low <= value if low_in else low < value) and (value <= high if high_in else value < high)):
            return f"must be {describe(within)}, got {value!r}"
    if choices is not None and value not in choices:
        return f"must be one of {', '.join(map(str, choices))}, got {value!r}"
    return None


def option(default, help, within=None, choices=None):
    """A Config field with its one-line help (which names the value's source, STYLE §1.8) and the
    values it may take: `within` an interval for a number, `choices` for a string. A float field
    is always checked to be finite."""
    return dataclasses.field(default=default, metadata={"help": help, "within": within, "choices": choices})


class ConfigError(ValueError):
    """A setting that a Config does not take: `field` (None for a check between fields) and
    `problem`, the words after the setting's name."""

    def __init__(self, field, problem):
        super().__init__(field, problem)
        self.field, self.problem = field, problem

    def __str__(self):
        return f"--{self.field.replace('_', '-')} {self.problem}" if self.field else self.problem


def validate(config, checks=()):
    """Check a Config dataclass: each field's type and range (its option's `within` and
    `choices`; floats finite), then `checks`, (ok, message) pairs that relate fields. Raises
    ConfigError for the first that fails."""
    for f in dataclasses.fields(config):
        why = problem(getattr(config, f.name), type(f.default), f.metadata.get("within"), f.metadata.get("choices"))
        if why:
            raise ConfigError(f.name, why)
    for ok, message in checks:
        if not ok:
            raise ConfigError(None, message)


def number(kind, within):
    """An argparse type for a plain flag: `kind(text)`, checked as validate checks a field."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {kind.__name__} value: {text!r}") from None
        why = problem(value, kind, within)
        if why:
            raise argparse.ArgumentTypeError(why)
        return value
    return parse


def nonempty(text):
    """An argparse type: a string flag given an empty value is a mistake (`--out ''`), not a default."""
    if text == "":
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def check_folder(path, flag):
    """`flag PATH` names a folder that is, or can be made, writable: PATH and the folders above it
    are folders, and the nearest that exists is writable. Writes nothing."""
    where = os.path.abspath(path)
    while not os.path.exists(where):
        where = os.path.dirname(where)
    if not os.path.isdir(where):
        fail(f"{flag} {path}: {where} is a file, not a folder")
    if not os.access(where, os.W_OK | os.X_OK):
        fail(f"{flag} {path}: {where} is not writable")


# --- the CLI over a Config dataclass ---------------------------------------------------------------
def add_config_flags(parser, cls, defaults=None, groups=None):
    """One --kebab-case flag per field of the dataclass `cls`; a bool field gets --flag / --no-flag,
    a string field with choices takes only those.

    A flag that is not given is absent from the parsed namespace, so `vars(args)` holds exactly
    the values the user gave. --help shows the value a run would use: `defaults` (a preset's
    values) where it names the field, else the field's default. `groups` ({title: the name of its
    first field}) sorts the flags under headings, in field order.
    """
    defaults, groups, target = defaults or {}, groups or {}, parser
    starts = {field: title for title, field in groups.items()}
    for f in dataclasses.fields(cls):
        if f.name in starts:
            target = parser.add_argument_group(starts[f.name])
        value = defaults.get(f.name, f.default)
        shown = f" (default: {value})" if value != "" else ""
        kwargs = dict(default=argparse.SUPPRESS, help=(f.metadata["help"] + shown).replace("%", "%%"))
        if isinstance(f.default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif isinstance(f.default, str):
            kwargs["type"] = nonempty
            kwargs["choices"] = f.metadata.get("choices")
        else:
            kwargs["type"] = type(f.default)
        target.add_argument("--" + f.name.replace("_", "-"), **kwargs)
