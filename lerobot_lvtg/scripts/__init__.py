"""Command-line entry points, one module per `lvtg-*` command (see `[project.scripts]`)."""
