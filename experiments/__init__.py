"""The research commands, each run as a script (``python experiments/<name>.py``) over ``apaa_jax.studies`` and
``apaa_jax.analysis``; a package so that the tests import a command and call its ``main``."""
