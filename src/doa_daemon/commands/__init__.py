"""The command lines of ``doa-daemon``'s commands, apart from the work they run.

Each module registers its command's options (``add_parser``) and holds a thin handler
that turns the parsed options into a call of the domain code it names, imported when
the command runs. So building the command line imports no numpy and no Numba (a test
holds it to that), and no domain module imports a command. :mod:`doa_daemon.cli`
assembles them with the service's own options.
"""
