"""Layer 4, applications: the command-line programs.

They run as ``scripts/*.py`` and as the ``demogen-*`` console scripts.

:data:`.args.COMMANDS` is the one table of the commands, their modules and their inputs and
outputs; each command module holds its ``main`` and nothing the library needs.
"""
