"""What Kestrel flies: mission files, the process runner, experiments and the ``kestrel`` CLI."""
