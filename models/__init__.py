"""The built-in model descriptions (TOML: ``tunnels/``, ``rigs/``, ``samples/``), installed as
the package data ``fbtrack._models`` (pyproject's ``package-dir``); see
:data:`fbtrack.models.MODELS_DIR`. Edit the TOML files, not this one: it only makes the folder a
package, which an editable install needs to map it."""
