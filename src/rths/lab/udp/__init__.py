"""The lab over UDP: a protocol (``docs/protocol.md``), the host backend that speaks it and
a lab server that serves any backend behind it on its own clock.

Modules: :mod:`~rths.lab.udp.protocol` (datagrams, message types, the channel table),
:mod:`~rths.lab.udp.host` (:class:`UdpBackend`, registered as backend ``"udp"``),
:mod:`~rths.lab.udp.server` (:class:`LabServer`, what ``rths lab-server`` runs),
:mod:`~rths.lab.udp.predictor` (the controller's ride-through of a late host,
:class:`~rths.lab.udp.predictor.CommandPredictor`), :mod:`~rths.lab.udp.fastio` (the
compiled per-sample receive).
"""

from rths.lab.udp.host import LinkSettings, UdpBackend, check_table
from rths.lab.udp.protocol import VERSION, ChannelTable, Msg, Status
from rths.lab.udp.server import LabServer, ServerSettings

__all__ = [
    "VERSION",
    "ChannelTable",
    "LabServer",
    "LinkSettings",
    "Msg",
    "ServerSettings",
    "Status",
    "UdpBackend",
    "check_table",
]
