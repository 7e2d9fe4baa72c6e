"""The package version, in the base part so every layer may record it."""

__version__ = "0.1.0"
