"""Modules that can be called as their main function.

``tb.fit`` and ``tb.continuation`` are modules (``import torchbundle.fit as m``
gives the module, as Python users expect) and also callables:
``tb.fit(...)`` is ``tb.fit.fit(...)``, so that code written when the package
root exported the functions under the modules' names keeps working.
"""
from __future__ import annotations

import inspect
import types


class CallableModule(types.ModuleType):
    """A module whose call is a call of its function named ``__call_target__``."""

    def __call__(self, *args, **kwargs):
        return getattr(self, self.__call_target__)(*args, **kwargs)


def make_callable(module: types.ModuleType, name: str) -> None:
    """Make ``module(...)`` call ``module.<name>(...)``, with that function's signature."""
    module.__class__ = CallableModule
    module.__call_target__ = name
    module.__signature__ = inspect.signature(getattr(module, name))
