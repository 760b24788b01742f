"""The ``qpid`` command line: the command group; the commands live in one module per
command group (``design``, ``studies``, ``fmi``), what they share in ``common``."""

from __future__ import annotations

import click

from fmu_qpid import atomic
from toolbox.cli import design, fmi, studies
from toolbox.cli.common import EXIT_BAD_INPUT, EXIT_DOES_NOT_HOLD, _fail


def exit_code(exc: BaseException) -> int | None:
    """The exit code of an exception a command lets through: 1 for a result that
    does not hold (infeasible, a failed check, a run that failed: InfeasibleError,
    RuntimeError), 2 for bad input (every ValueError: the strict layer's InputError, a
    refused certificate or sample time; an OSError such as a file that cannot be read;
    a TypeError or KeyError), None for a bug. A file that could not be written
    (fmu_qpid.atomic.WriteError: a full disk, a file size limit) is 1: the input was
    fine, the result could not be delivered (the earlier file is kept)."""
    from fmu_qpid.atomic import WriteError
    from toolbox.design.lmi import InfeasibleError

    if isinstance(exc, WriteError):
        return EXIT_DOES_NOT_HOLD
    if isinstance(exc, ValueError) or isinstance(exc, (OSError, TypeError, KeyError)):
        return EXIT_BAD_INPUT
    if isinstance(exc, (InfeasibleError, RuntimeError)):
        return EXIT_DOES_NOT_HOLD
    return None


class _Qpid(click.Group):
    """The command group: no traceback ever reaches the user (exit-code rule above)."""

    def invoke(self, ctx: click.Context):
        """click's invoke: an exception that is not click's own ends the command with one
        message and the exit code of :func:`exit_code` (a bug: exit 1 and a request to
        report it)."""
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except Exception as exc:  # noqa: BLE001 - every failure becomes one message
            code = exit_code(exc)
            msg = str(exc) or type(exc).__name__
            if code is None:
                msg = (f"internal error ({type(exc).__name__}): {msg} - this is a bug in "
                       "fmu-qpid; please report it with the command that made it")
                code = EXIT_DOES_NOT_HOLD
            _fail(msg, code)
        finally:
            atomic.release_all()        # (the outputs the command claimed)


@click.group(cls=_Qpid, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="fmu-qpid")
def main() -> None:
    """fmu-qpid: finite-time implicit PID control of quadrotors (Wang, Polyakov, Zheng 2022).

    Exit codes: 0 done, 1 a result that does not hold (not certified,
    infeasible, a failed check or run), 2 bad input.
    """
    from toolbox.threads import one_thread_by_default
    one_thread_by_default()     # (small dense algebra: BLAS threads only cost; OPENBLAS_NUM_THREADS wins)


for _command in (design.certify, design.design, design.verify_cmd,
                 studies.reproduce, studies.demo, studies.compare_cmd, studies.campaign,
                 fmi.build_fmu, fmi.build_kernel_cmd, fmi.build_plant, fmi.cosim):
    main.add_command(_command)
del _command


if __name__ == "__main__":  # pragma: no cover
    main()
