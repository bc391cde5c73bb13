"""The one error type of the importers, so that a CLI can report bad input without a traceback."""


class DataImportError(ValueError):
    """Bad input to an importer (missing topic or field, unknown encoding, inconsistent episode, ...).

    Messages name the bag/file, topic or HDF5 path, and episode concerned.
    """
