"""Errors of the estimator, in the tree rooted at ``PedalcalError``."""

from pedalcal.protocol.errors import PedalcalError


class EstimatorError(PedalcalError):
    """Bad arguments to an estimator function."""

    exit_code = 2


class NoUsableData(EstimatorError):
    """The recording holds no data the method can use (exit 1: the procedure ran and failed)."""

    exit_code = 1
