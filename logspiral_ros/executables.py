"""The executables of the package: one table read by setup.py and by ``python -m logspiral_ros``.

Kept free of imports so setup.py can read it without the runtime dependencies.
"""

EXECUTABLES = {
    'model': 'logspiral_ros.tools.model_cli:main',
}
