"""The USB serial adapter between the host and the RS485 chain: its latency timer.

An FTDI adapter (U2D2, USB2Dynamixel, FT232-based RS485 dongles) does not hand each byte it
receives from the bus to the host at once: it collects them and sends a USB packet when its
buffer holds a full packet's payload (62 bytes of a 64-byte bulk packet) or when the latency
timer runs out (FTDI AN232B-04: 16 ms by default; ROBOTIS recommends setting it to 1 ms). A
Sync Read's last few status bytes therefore reach the host up to one latency timer late.

:func:`usb_delivery` turns the times the chain's replies reach the adapter into the times they
reach the host; the in-process port and the pty link both use it. Host to adapter is not delayed
(the host's writes go out as USB packets at once). Does not model: USB frame scheduling (the
1 ms full-speed frame), the adapter's event characters, other USB traffic.
"""

from __future__ import annotations

from snake_hil.emulator.dynamixel.chain import Reply

#: payload bytes of one full-speed USB bulk packet from an FTDI chip (64 minus 2 status bytes)
USB_PACKET_PAYLOAD = 62


def usb_delivery(replies: list[Reply], latency_timer: float) -> list[Reply]:
    """The replies (in time order) as the host receives them behind an adapter with ``latency_timer`` [s].

    Bytes wait in the adapter until it holds ``USB_PACKET_PAYLOAD`` bytes (sent when the byte that
    fills it arrives) or until ``latency_timer`` has passed since the oldest waiting byte arrived.
    A reply may so be split over two deliveries; 0 returns ``replies`` unchanged."""
    if latency_timer <= 0 or not replies:
        return replies
    out: list[Reply] = []
    waiting = bytearray()
    oldest = 0.0
    ids: tuple[int, ...] = ()

    def flush(at: float, size: int) -> None:
        nonlocal ids
        out.append(Reply(at, bytes(waiting[:size]), ids))
        del waiting[:size]
        ids = ()

    for reply in replies:
        if waiting and reply.time > oldest + latency_timer:
            flush(oldest + latency_timer, len(waiting))
        if not waiting:
            oldest = reply.time
        waiting.extend(reply.data)
        ids = ids + tuple(reply.ids)
        while len(waiting) >= USB_PACKET_PAYLOAD:
            flush(reply.time, USB_PACKET_PAYLOAD)
            oldest = reply.time
    if waiting:
        flush(oldest + latency_timer, len(waiting))
    return out
