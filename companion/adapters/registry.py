"""Which plugin speaks to an autopilot: the list of plugins and the one choice per link.

Owns: :data:`PLUGINS` (in the order they are asked) and :class:`PluginChooser` (the ``--adapter``
choice: ``auto`` recognises, ``sitl`` forces the SITL's plugin, ``none`` keeps the recognised
plugin's reading of the link but commands nothing). Must not touch: sockets, clocks, decisions;
how each plugin recognises its autopilot is that plugin's (:mod:`companion.adapters.plugin`).
"""

from __future__ import annotations

from typing import Any

from companion.adapters import ardupilot, monitor, px4, sitl
from companion.adapters.base import Adapter, AutopilotIdentity
from companion.adapters.monitor import MonitorOnlyAdapter
from companion.adapters.plugin import AutopilotPlugin

#: Every plugin that can recognise its autopilot; :data:`FALLBACK` takes the rest.
PLUGINS: tuple[AutopilotPlugin, ...] = (ardupilot.PLUGIN, px4.PLUGIN, sitl.PLUGIN)
FALLBACK = monitor.PLUGIN

#: ``--adapter`` values
ADAPTER_CHOICES = ("auto", "sitl", "none")


class PluginChooser:
    """The link's one choice of plugin (see the module docstring); ``kind`` is ``--adapter``."""

    def __init__(self, kind: str = "auto", plugins: tuple[AutopilotPlugin, ...] = PLUGINS) -> None:
        if kind not in ADAPTER_CHOICES:
            raise ValueError(f"adapter {kind!r}: one of {', '.join(ADAPTER_CHOICES)}")
        self.kind = kind
        self.plugins = plugins

    def by_heartbeat(self, autopilot: AutopilotIdentity) -> AutopilotPlugin | None:
        """The plugin that recognises ``autopilot`` by its HEARTBEAT, or None (ask its version)."""
        if self.kind == "sitl":
            return sitl.PLUGIN
        return next((p for p in self.plugins if p.by_heartbeat is not None and p.by_heartbeat(autopilot)),
                    None)

    def by_version(self, autopilot: AutopilotIdentity, version: Any) -> AutopilotPlugin:
        """The plugin that recognises the AUTOPILOT_VERSION ``version``, else the fallback."""
        return next((p for p in self.plugins if p.by_version is not None and p.by_version(version)), FALLBACK)

    def unidentified(self, autopilot: AutopilotIdentity) -> AutopilotPlugin:
        """No plugin recognised the heartbeat and no AUTOPILOT_VERSION came in time."""
        return FALLBACK

    def adapter(self, plugin: AutopilotPlugin, autopilot: AutopilotIdentity, link: Any,
                assume_accepted: bool) -> Adapter:
        """The adapter that says actions to ``autopilot`` (monitor-only for ``--adapter none``)."""
        if self.kind == "none":
            return MonitorOnlyAdapter("--adapter none")
        return plugin.make_adapter(autopilot, link, assume_accepted)


__all__ = ["ADAPTER_CHOICES", "FALLBACK", "PLUGINS", "PluginChooser"]
