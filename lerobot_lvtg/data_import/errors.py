"""The one error type of the importers, so that a CLI can report bad input without a traceback."""

from lerobot_lvtg.utils.errors import UsageError


class DataImportError(UsageError):
    """Bad input to an importer (missing topic or field, unknown encoding, inconsistent episode, ...).

    Messages name the bag/file, topic or HDF5 path, and episode concerned. A `UsageError` (and so a
    `ValueError`): the `lvtg-import-*` commands report it in one line with exit status 2.
    """
