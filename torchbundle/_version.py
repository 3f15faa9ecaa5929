"""The library's version, in a leaf module (no imports) so that io and the
command line can read it without importing the package root."""

__version__ = "0.1.0"
