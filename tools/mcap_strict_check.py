"""Every message of a flight log through mcap-ros2-support's decoder, the strict reader
Foxglove's tooling uses for ros2msg/cdr (issue 13): counts per channel, and every refusal.

    python tools/mcap_strict_check.py LOG.mcap      # exit 1 if any message is refused
"""

import collections
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path: str) -> int:
    factory = DecoderFactory()
    n: collections.Counter = collections.Counter()
    bad: collections.Counter = collections.Counter()
    decoders: dict = {}
    with open(path, "rb") as fh:
        for schema, ch, msg in make_reader(fh).iter_messages():
            try:
                dec = decoders.get(ch.id)
                if dec is None:  # the schema itself may be refused (a field name)
                    dec = decoders[ch.id] = factory.decoder_for(ch.message_encoding, schema)
                dec(msg.data)
                n[(ch.topic, schema.name)] += 1
            except Exception as exc:  # noqa: BLE001 - every refusal is counted and shown
                bad[(ch.topic, f"{type(exc).__name__}: {exc}"[:160])] += 1
    for (topic, schema), count in sorted(n.items()):
        print(f"  {topic:26s} {schema:40s} {count:6d} decoded")
    print(f"  total {sum(n.values())} decoded, {sum(bad.values())} refused")
    for (topic, why), count in sorted(bad.items()):
        print(f"  REFUSED {count} on {topic}: {why}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
