"""Layer 0, the foundations: the exceptions every layer raises (:mod:`.errors`: one base class, a subclass per kind,
caught at the command line for a one-line message) and the settings machinery (:mod:`.settings`: frozen
dataclasses with documented, range-checked fields, read from YAML with the key path in every error).
"""
