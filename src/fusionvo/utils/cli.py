"""What every command-line entry point shares: where the configs are, and the error policy.

Every entry point (``fusionvo.train``, ``fusionvo.odometry``, ``fusionvo.evaluate``, ``fusionvo.report``,
``fusionvo.convert``, ``fusionvo.study``, ``fusionvo.data.synthetic``) has a ``main(argv=None)`` that runs it
in-process: ``argv`` stands for ``sys.argv[1:]`` (:func:`run_hydra_app` for the Hydra apps, :func:`run_main`
for the others) and a failure ends in ``SystemExit`` with one of these codes:

======== ==================================================================================================
code     what the console (stderr) gets: ONE line, never a traceback
======== ==================================================================================================
0        nothing: done
2        bad input (:func:`is_bad_input`: a missing, unreadable or malformed file, a wrong value or key, a
         config Hydra cannot compose), found before or during the run: ``error: <what, naming the file, key
         or value, and what is expected>``
1        a run that failed although its input was fine (``failures``, e.g. a non-finite loss):
         ``error: <why>``
1        a bug in fusionvo: ``error: internal error: <Type>: <message> (full traceback in <log>)``
1        a multirun in which some jobs failed, after every job ran:
         ``error: K of N jobs failed: <their folders> (...)``
130, 143 ``fusionvo.callbacks.TrainingInterrupted`` (SIGINT, SIGTERM): its own one-line message
======== ==================================================================================================

The traceback goes to the run's log file: Hydra's job log ``<run_dir>/<task>.log`` (``train.log``; in a
multirun the job's own), or for an internal error of an entry point without a log file, a fresh file under
``<temp dir>/fusionvo-errors/``. ``debug=true`` (a key of every entry config) or ``HYDRA_FULL_ERROR=1``
prints it on the console too.

Multirun (``-m``): each job runs under :func:`run_job` with ``keep_going``: a failed job is recorded (its
``metrics.json``, a log line naming the error and the log file) and the sweep goes on with the next job.
The summary line and exit code 1 count the jobs this process ran, i.e. every job with Hydra's ``basic``
launcher (the default) and the sweepers on top of it (optuna). A launcher that runs the jobs in other
processes (``hydra/launcher=local`` or ``slurm``, submitit) hands the parent nothing to count: there the
sweep exits 0 and each job's ``metrics.json`` (``"status": "failed"``) says whether it failed.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn, TypeVar


def _conf_dir() -> Path:
    """``conf/`` of the checkout (a source tree or an editable install), else the copy that a built
    package carries as ``fusionvo/conf`` (setup.py)."""
    package = Path(__file__).resolve().parents[1]
    checkout = package.parents[1] / "conf"
    return checkout if (checkout / "train.yaml").is_file() else package / "conf"


#: The entry points' Hydra config path.
CONF_DIR = _conf_dir()


def launch_dir() -> str:
    """``${launch_dir:}``: the directory the command started in (Hydra's ``hydra.runtime.cwd``).

    Hydra's sweepers resolve ``hydra.sweep.dir`` before they set the config that ``${hydra:runtime.cwd}``
    reads; until then the process is still in the directory it started in, so that one is returned.
    """
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    cwd = OmegaConf.select(HydraConfig.get(), "runtime.cwd") if HydraConfig.initialized() else None
    return str(cwd or os.getcwd())


def register_resolvers() -> None:
    """Register ``${launch_dir:}`` (``conf/paths/default.yaml``'s root); idempotent."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("launch_dir"):
        OmegaConf.register_new_resolver("launch_dir", launch_dir)


register_resolvers()
USER_ERROR_EXIT = 2
FAILED_EXIT = 1
#: Exceptions that mean bad input (besides OmegaConf's and Hydra's own errors, :func:`is_bad_input`).
USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError,
)
# the user's own HYDRA_FULL_ERROR while run_hydra_app sets it (and in the processes a run starts, e.g. DDP)
_USER_FULL_ERROR = "FUSIONVO_USER_HYDRA_FULL_ERROR"
_TRUE = ("true", "1", "yes", "on")

T = TypeVar("T")
log = logging.getLogger(__name__)


def fail(message: str) -> NoReturn:
    """Report bad input in one line and exit with :data:`USER_ERROR_EXIT`."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(USER_ERROR_EXIT)


@contextmanager
def one_line_errors(types: tuple[type[BaseException], ...] = USER_ERRORS) -> Iterator[None]:
    """Turn ``types`` raised inside the block into :func:`fail` (its one-line message)."""
    try:
        yield
    except types as err:
        fail(one_line(err))


def root_cause(err: BaseException) -> BaseException:
    """The error a constructor raised, not Hydra's ``InstantiationException`` around it."""
    from hydra.errors import InstantiationException

    while isinstance(err, InstantiationException) and err.__cause__ is not None:
        err = err.__cause__
    return err


def is_multirun() -> bool:
    """Whether this process runs a job of a Hydra multirun (``-m``)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def is_rank_zero() -> bool:
    """Whether this is the first process of a distributed run (or the only one)."""
    return all(int(os.environ.get(var, "0")) == 0 for var in ("RANK", "LOCAL_RANK", "NODE_RANK"))


# ------------------------------------------------------------------------------------ the one line


def is_bad_input(err: BaseException) -> bool:
    """Whether ``err`` means bad input: :data:`USER_ERRORS`, or an OmegaConf or Hydra error (a config
    value of the wrong type, an unknown key, an override Hydra cannot parse or compose)."""
    from omegaconf.errors import OmegaConfBaseException

    kinds: tuple[type[BaseException], ...] = (*USER_ERRORS, OmegaConfBaseException)
    try:
        from hydra.errors import HydraException

        kinds = (*kinds, HydraException)
    except ImportError:  # pragma: no cover - hydra is a dependency
        pass
    return isinstance(err, kinds)


_OMEGACONF_DETAILS = ("full_key:", "object_type=", "reference_type=", "object_type:")


def _join(lines: Sequence[str]) -> str:
    text = ""
    for line in lines:
        text = line if not text else f"{text}{' ' if text[-1] in '.:;,' else '; '}{line}"
    return text


def one_line(err: BaseException) -> str:
    """The message of ``err`` as one line: an OmegaConf error's key first, Hydra's OmegaConf cause after it,
    a DataLoader worker's error as its original message (not the traceback the worker wrapped in it)."""
    from omegaconf.errors import OmegaConfBaseException

    text = str(err)
    if "Original Traceback" in text:  # re-raised from a DataLoader worker: its last line is "Type: message"
        last = text.rstrip().splitlines()[-1]
        name, sep, rest = last.partition(": ")
        text = rest if sep and name.replace(".", "").isidentifier() else last
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if "Config search path:" in lines:  # Hydra's missing config option: the options, not where it looked
        lines = lines[:lines.index("Config search path:")]
    key = None
    if isinstance(err, OmegaConfBaseException):
        key = getattr(err, "full_key", None)
        lines = [line for line in lines if not line.startswith(_OMEGACONF_DETAILS)]
    message = _join(lines) or type(err).__name__
    if key and key not in message:
        message = f"{key}: {message}"
    cause = err.__cause__
    if cause is not None and not isinstance(err, OmegaConfBaseException) and isinstance(cause, OmegaConfBaseException):
        reason = one_line(cause)  # Hydra's "Could not override 'x'" and why
        message = message if reason in message else f"{message} ({reason})"
    return message


def wants_traceback(debug: Any = False) -> bool:
    """``debug=true`` or the user's ``HYDRA_FULL_ERROR=1``: the console gets the traceback too."""
    user = os.environ.get(_USER_FULL_ERROR, os.environ.get("HYDRA_FULL_ERROR", ""))
    return str(debug).strip().lower() in _TRUE or user == "1"


def debug_requested(argv: Sequence[str]) -> bool:
    """Whether a command line sets ``debug=true`` (read before a config is composed)."""
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key.lstrip("+") == "debug" and value.strip().lower() in _TRUE:
            return True
    return False


def _interrupt(err: BaseException) -> BaseException | None:
    """``err`` (or its cause) when it is a ``fusionvo.callbacks.TrainingInterrupted``, else None."""
    callbacks = sys.modules.get("fusionvo.callbacks")  # not imported: nothing of it can have been raised
    kind = getattr(callbacks, "TrainingInterrupted", None)
    if not isinstance(kind, type):
        return None
    for candidate in (err, root_cause(err)):
        if isinstance(candidate, kind):
            return candidate
    return None


def exit_for(
    err: BaseException,
    *,
    prog: str = "fusionvo",
    debug: Any = False,
    failures: tuple[type[BaseException], ...] = (),
    quiet: tuple[type[BaseException], ...] = (),
    logger: logging.Logger = log,
) -> NoReturn:
    """Report ``err`` under the policy of the module docstring and exit.

    The log files of ``logger`` (Hydra's job log) get the traceback (``quiet`` types: the message only);
    the console gets one line, and with :func:`wants_traceback` the traceback before it.
    """
    from fusionvo.utils.logs import log_split, write_error_log

    interrupted = _interrupt(err)
    if interrupted is not None:
        log_split(logger, logging.WARNING, f"{prog} interrupted: {interrupted}", console=False)
        print(str(interrupted), file=sys.stderr)
        sys.exit(int(getattr(interrupted, "exit_code", 130)))
    message = one_line(err)
    if wants_traceback(debug):
        import traceback

        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    logs = log_split(logger, logging.ERROR, f"{prog} failed: {type(err).__name__}: {message}",
                     None if isinstance(err, quiet) else err, console=False)
    if is_bad_input(err):
        print(f"error: {message}", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)
    from fusionvo.utils.atomic import WriteError

    if isinstance(err, (*failures, WriteError)):  # WriteError: a full disk, an unwritable folder
        print(f"error: {message}", file=sys.stderr)
        sys.exit(FAILED_EXIT)
    where = logs[0] if logs else write_error_log(prog, err)
    print(f"error: internal error: {type(err).__name__}: {message} (full traceback in {where})", file=sys.stderr)
    sys.exit(FAILED_EXIT)


# ----------------------------------------------------------------------------------- a job's body


@dataclass
class SweepTally:
    """The jobs of a multirun this process ran, and the folders of those that failed."""

    jobs: int = 0
    failed: list[str] = field(default_factory=list)

    def reset(self) -> None:
        self.jobs, self.failed = 0, []

    def exit_if_failed(self) -> None:
        """After the sweep: one summary line and exit code 1 when a job failed."""
        if self.failed:
            print(f"error: {len(self.failed)} of {self.jobs} jobs failed: {', '.join(self.failed)} "
                  f"(each one's metrics.json and log file say why)", file=sys.stderr)
            sys.exit(FAILED_EXIT)


#: The multirun of this process (reset by :func:`run_hydra_app`).
SWEEP = SweepTally()


def _job_dir() -> str:
    try:
        from hydra.core.hydra_config import HydraConfig

        return str(HydraConfig.get().runtime.output_dir)
    except Exception:  # noqa: BLE001 - no Hydra job: the folder is unknown
        return "?"


def run_job(
    job: Callable[[], T],
    *,
    on_failure: Callable[[BaseException], None] | None = None,
    usage_errors: tuple[type[BaseException], ...] = (),
    failures: tuple[type[BaseException], ...] = (),
    keep_going: bool = False,
    debug: Any = False,
    prog: str = "fusionvo",
    logger: logging.Logger = log,
) -> T | None:
    """Run a Hydra job's body under the error policy of the module docstring.

    On an exception (Hydra's instantiation wrapper removed, :func:`root_cause`): ``on_failure(err)`` (e.g.
    write the failure record; its own error is logged, never raised), then

    - ``keep_going`` (a multirun): the traceback to the job's log file, one log line on the console
      (``job failed: <Type>: <message> (traceback in <log>)``), the job's folder in :data:`SWEEP`, and
      None returned: the sweep goes on with its next job;
    - else :func:`exit_for`: one ``error: ...`` line and the exit code (``usage_errors``: bad input whose
      log record needs no traceback; ``failures``: exit code 1 without "internal error").

    A ``TrainingInterrupted`` ends the process (and the sweep) with its own line and exit code, without
    a failure record: ``resume_interrupted`` goes on from its ``last.ckpt``.
    """
    from fusionvo.utils.logs import log_files, log_split

    if keep_going:
        SWEEP.jobs += 1
    try:
        return job()
    except BaseException as raised:
        if _interrupt(raised) is not None:
            exit_for(raised, prog=prog, debug=debug, logger=logger)
        if not isinstance(raised, Exception):
            raise
        err = root_cause(raised)
        if on_failure is not None:
            try:
                on_failure(err)
            except Exception as record_err:  # noqa: BLE001 - the job's own error is the one to report
                logger.error("could not record the failure: %s", record_err)
        if not keep_going:
            exit_for(err, prog=prog, debug=debug, failures=failures, quiet=usage_errors, logger=logger)
        quiet = isinstance(err, usage_errors)
        files = [] if quiet else log_files(logger)
        where = f" (traceback in {files[0]})" if files else ""
        log_split(logger, logging.ERROR, f"job failed: {type(err).__name__}: {one_line(err)}{where}",
                  None if quiet else err, console_traceback=wants_traceback(debug))
        SWEEP.failed.append(_job_dir())
        return None


# ------------------------------------------------------------------------------------ entry points


@contextmanager
def _command_line(args: Sequence[str]) -> Iterator[None]:
    """``sys.argv[1:] = args`` and Hydra raising its errors (``HYDRA_FULL_ERROR=1``) inside the block."""
    saved_argv = sys.argv
    saved_env = {key: os.environ.get(key) for key in ("HYDRA_FULL_ERROR", _USER_FULL_ERROR)}
    sys.argv = [saved_argv[0] if saved_argv else "fusionvo", *args]
    if saved_env[_USER_FULL_ERROR] is None:
        os.environ[_USER_FULL_ERROR] = saved_env["HYDRA_FULL_ERROR"] or ""
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises instead of printing its own report
    try:
        yield
    finally:
        sys.argv = saved_argv
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_hydra_app(
    task: Callable[[Any], Any],
    config_name: str,
    argv: Sequence[str] | None = None,
    *,
    prog: str,
    before: Callable[[list[str]], None] | None = None,
) -> None:
    """Run the Hydra task function ``task`` of ``conf/<config_name>.yaml`` on the command line ``argv``
    (None: ``sys.argv[1:]``), in this process, under the error policy of the module docstring.

    ``task`` must be defined in the entry point's own module: Hydra names the job (and its log file,
    ``<task>.log``) after it. ``before(args)`` checks the command line before Hydra composes. An error
    outside the task function's own :func:`run_job` (an override Hydra rejects, a missing config group
    option) is bad input: one line, exit code 2. After a multirun: :meth:`SweepTally.exit_if_failed`.
    """
    import hydra

    args = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(args)
    SWEEP.reset()
    app = hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name=config_name)(task)
    with _command_line(args):
        try:
            if before is not None:
                before(args)
            app()
        except Exception as raised:  # noqa: BLE001 - the policy decides what it is
            exit_for(root_cause(raised), prog=prog, debug=debug)
    SWEEP.exit_if_failed()


def run_main(body: Callable[[list[str]], T], argv: Sequence[str] | None = None, *, prog: str) -> T:
    """Run a plain (not Hydra) entry point's ``body(args)`` on ``argv`` (None: ``sys.argv[1:]``) under the
    error policy of the module docstring; ``debug=true`` among the arguments shows tracebacks."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        return body(args)
    except Exception as raised:  # noqa: BLE001 - the policy decides what it is
        exit_for(root_cause(raised), prog=prog, debug=debug_requested(args))


def require(cfg: Any, key: str, usage: str) -> Any:
    """``cfg``'s value at the dotted ``key``; a ``???`` left unset (or no such key) is bad input naming
    the key: ``<key> is required: <usage>``."""
    from omegaconf import OmegaConf

    parent, _, leaf = key.rpartition(".")
    node = OmegaConf.select(cfg, parent, throw_on_missing=False) if parent else cfg
    if node is None or leaf not in node or OmegaConf.is_missing(node, leaf):
        raise ValueError(f"{key} is required: {usage}")
    return node[leaf]
