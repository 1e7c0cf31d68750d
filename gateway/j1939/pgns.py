"""PGN numbers the gateway refers to by name (J1939-21 / -71 / -81)."""

from __future__ import annotations

TSC1 = 0x0000  # 0, PDU1 (DA = engine)
TP_DT = 0xEB00  # 60160, transport protocol data transfer
TP_CM = 0xEC00  # 60416, transport protocol connection management
REQUEST = 0xEA00  # 59904
ADDRESS_CLAIMED = 0xEE00  # 60928
EEC2 = 0xF003  # 61443
EEC1 = 0xF004  # 61444
ETC2 = 0xF005  # 61445
ERC1 = 0xF000  # 61440
EBC1 = 0xF001  # 61441
ETC1 = 0xF002  # 61442
CVW = 0xFE70  # 65136
DM1 = 0xFECA  # 65226
EEC3 = 0xFEDF  # 65247
ET1 = 0xFEEE  # 65262
AMB = 0xFEF5  # 65269
IC1 = 0xFEF6  # 65270
VEP1 = 0xFEF7  # 65271
VDHR = 0xFEC1  # 65217
EC1 = 0xFEE3  # 65251
VDS = 0xFEE8  # 65256
CCVS1 = 0xFEF1  # 65265
LFE1 = 0xFEF2  # 65266

BY_NAME: dict[str, int] = {
    "TSC1": TSC1,
    "TP.DT": TP_DT,
    "TP.CM": TP_CM,
    "RQST": REQUEST,
    "AddressClaimed": ADDRESS_CLAIMED,
    "EEC2": EEC2,
    "EEC1": EEC1,
    "ETC2": ETC2,
    "VDHR": VDHR,
    "EC1": EC1,
    "VDS": VDS,
    "CCVS1": CCVS1,
    "LFE1": LFE1,
    "ERC1": ERC1,
    "EBC1": EBC1,
    "ETC1": ETC1,
    "CVW": CVW,
    "DM1": DM1,
    "EEC3": EEC3,
    "ET1": ET1,
    "AMB": AMB,
    "IC1": IC1,
    "VEP1": VEP1,
}
