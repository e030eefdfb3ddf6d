"""setuptools build hook, for one setting pyproject.toml cannot express: the package list.

The packages are discovered (``fbtrack`` and every subpackage), plus the top-level ``models/``
folder installed as ``fbtrack._models`` with its data subfolders (pyproject's
``[tool.setuptools.package-dir]``); discovery alone cannot map that folder. Every other setting
is in pyproject.toml.
"""

from setuptools import find_namespace_packages, find_packages, setup

data_dirs = find_namespace_packages("models", exclude=["__pycache__", "*.__pycache__"])
setup(packages=[*find_packages(include=["fbtrack", "fbtrack.*"]), "fbtrack._models",
                *(f"fbtrack._models.{d}" for d in data_dirs)])
