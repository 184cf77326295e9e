"""The ``cps-controller`` command: :mod:`.main` parses and dispatches to :mod:`.commands`
(one module per subcommand); :mod:`.logsetup`, :mod:`.progress` and :mod:`.buildinfo` help.

This is the composition root's outer shell: it loads the configuration, asks the drivers'
build functions for their parts, configures logging (the only place that does) and turns
``CpsError`` into exit status 2.
"""
