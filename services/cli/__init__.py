"""The command line, ``sensorimotor``: an application layer above the library
(``shared/sensorimotor``) and the service shells, which it starts and reaches.  Nothing
below imports it."""
