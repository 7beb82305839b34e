"""Sub-commands of the ``oidviz`` CLI; each module defines ``register(subparsers)``."""
