"""epuck_bridge: wheel commands to GCtronic e-pucks over Bluetooth (RFCOMM serial)."""
