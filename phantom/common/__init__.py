"""Project plumbing shared by all three packages (phantom, render, sdmnet); holds no geometry.

``config`` is the TOML/dataclass configuration machinery and the user-error types, ``cli`` the command-line
plumbing (sub-commands, ``--debug``, exit codes), ``files`` the atomic (temporary name, then rename) writers.
It lives inside ``phantom`` only because the design card allows three packages; it imports none of them.
"""
