"""Register the extension: preferences, properties, operators, panels; unregister in reverse."""

from .. import operators, panels
from . import jobs, preferences, properties

modules = (preferences, properties, operators, panels)


def register():
    for module in modules:
        module.register()


def unregister():
    jobs.stop_backend()  # no backend process outlives the extension
    for module in reversed(modules):
        module.unregister()
