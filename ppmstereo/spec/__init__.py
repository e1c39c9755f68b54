"""The floor every command stands on, without torch: the config schema, its loader and migration,
the closed choices and the catalog of every open one (networks, encoders, context encoders,
memory policies, datasets, released architectures).

    schema.py    typed dataclasses (Config and its sections)
    loader.py    load_config(paths, overrides), config_from_dict (stored configs)
    migrate.py   older layouts -> today's (CONFIG_VERSION)
    plugins.py   the config's imports: (plug-in modules and files)
    choices.py   keys with a closed set of names
    catalog.py   kinds -> names -> entries (options dataclass, summary, dotted path of the builder)
    builtins.py  the built-in entries and their options dataclasses
    options.py   the catalog check of a config (names registered, options typed)

``tests/test_spec.py`` checks that loading every shipped config imports no torch.
"""

from ppmstereo.spec import builtins as _builtins  # noqa: F401  (registers the built-in names)
