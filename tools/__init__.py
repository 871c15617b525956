"""Developer tools run from a checkout (``python -m tools.…`` in the repository root); not
part of the installed packages."""
