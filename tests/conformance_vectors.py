"""Decoded values of the real recordings in ../shared/data/prophesee, from its SOURCES.md.

Each value there is asserted by the upstream project's own tests or reproduced by several
independent decoders (OpenEB-style reference, evlib, faery). Times are absolute microseconds.
"""

from __future__ import annotations

# file -> expected summary. first/last are (x, y, p, t); triggers are (p, id, t).
VECTORS = {
    "expelliarmus__evt3_sample.raw": dict(
        encoding="EVT3", width=1280, height=720, n=219596, on=115532, t_min=11718656, t_max=11727457,
        first=[(874, 200, 0, 11718656), (806, 200, 1, 11718656), (882, 201, 0, 11718656),
               (1085, 201, 1, 11718656), (1235, 201, 1, 11718656)],
        last=(1218, 572, 1, 11727457), sum_t=2574324900467, sum_x=159113225, sum_y=85638051,
        sha256="bffaa119a5322a7c162af9862a810dfd1d65ba525a896744bb5ead0777f1def0", n_triggers=0),
    "expelliarmus__evt3_pedestrians_5000ev.raw": dict(
        encoding="EVT3", width=1280, height=720, n=5000, on=2894, t_min=5840504, t_max=5885714,
        first=[(707, 297, 0, 5840504), (592, 301, 0, 5840507), (997, 313, 0, 5840511),
               (682, 283, 1, 5840526), (150, 331, 1, 5840526)],
        last=(598, 260, 0, 5885714), sum_t=29310165280, sum_x=3415152, sum_y=1425333,
        sha256="89019ee938564af39d4235514c1269c19f767fe858a274d65cb7914fd1f16662", n_triggers=0),
    "expelliarmus__evt2_sample.raw": dict(
        encoding="EVT2", width=640, height=480, n=539481, on=367855, t_min=1317888, t_max=1367888,
        first=[(237, 121, 1, 1317888), (246, 121, 1, 1317888), (248, 132, 1, 1317888),
               (239, 133, 1, 1317888), (256, 134, 1, 1317888)],
        last=(210, 142, 1, 1367888), sum_t=724340275912, sum_x=171811022, sum_y=110162026,
        sha256="b1173ac6d2fa825b244a4fb1c408d2b32b0675a4fb6792824410b7632c2ef9bb", n_triggers=0),
    "faery__evt2.raw": dict(
        encoding="EVT2", width=640, height=480, n=521252, on=185861, t_min=913716224, t_max=913812095,
        first=[(35, 443, 1, 913716224), (36, 443, 1, 913716224), (74, 443, 1, 913716224),
               (75, 443, 1, 913716224), (72, 443, 1, 913716224)],
        last=(12, 471, 0, 913812095), sum_t=476298094656969, sum_x=128979953, sum_y=216346680,
        sha256="3013c535639a13fd6ba1f323750701bd4acff79a15315ad3d39c544c4d610dc6", n_triggers=0),
    "expelliarmus__ncars_dat_sample.dat": dict(
        encoding="DAT", n=4407, on=1671, t_min=0, t_max=99937,
        first=[(6, 18, 1, 0), (42, 35, 0, 66), (38, 19, 0, 89), (27, 24, 1, 94), (41, 38, 1, 95)],
        last=(48, 47, 1, 99937), sum_t=239318661, sum_x=108033, sum_y=134194,
        sha256="711cfd4b43578c13d86622af3ac73654f23e37e7a367eb8417813d5d481503b5", n_triggers=0),
    "tonic__sample_ncars.dat": dict(
        encoding="DAT", n=2009, on=1350, t_min=0, t_max=99952,
        first=[(25, 8, 0, 0), (67, 35, 0, 35), (56, 27, 1, 152), (74, 39, 1, 202), (49, 28, 1, 244)],
        last=(75, 28, 1, 99952), sum_t=98196680, sum_x=93457, sum_y=40463,
        sha256="b317fe3fca5c998e517be90fdbd8e2d4292cdbfda506fd82977376f6cb81308b", n_triggers=0),
    "event_camera_codecs__evt3_trigger_1280x720.raw": dict(
        encoding="EVT3", width=1280, height=720, n=82469, on=41439, t_min=14224870, t_max=15476187,
        first=[(354, 604, 1, 14224870), (835, 577, 1, 14224883), (54, 188, 0, 14224884),
               (67, 110, 0, 14224890), (732, 333, 0, 14224895)],
        last=(15, 157, 0, 15476187), sum_t=1222326831810, sum_x=42078718, sum_y=31656267,
        sha256="c8360b34796234343689bddec93844fe4c948282c110eb1da24781c7435b2fbe",
        n_triggers=2, triggers=[(0, 0, 14547491), (1, 0, 14549491)], trigger_sum_t=29096982),
    "event_camera_py__test_events_1_evt3_640x480.raw": dict(
        encoding="EVT3", width=640, height=480, n=343474, on=125183, t_min=7139845, t_max=9218023,
        first=[(479, 441, 0, 7139845), (503, 443, 0, 7139854), (340, 219, 0, 7139856),
               (1, 393, 0, 7139858), (560, 384, 0, 7139868)],
        last=(39, 374, 0, 9218023), sum_t=2851601611994, sum_x=116731888, sum_y=80879209,
        sha256="fc6614b1f0000461c07e1aec08c0646cdb8c3eb65dea05b2d0838c66c0f67041",
        n_triggers=4157, trigger_rising=2079, trigger_ids={6},
        triggers_head=[(1, 6, 7139840), (0, 6, 7140340), (1, 6, 7140840), (0, 6, 7141340)],
        trigger_last=(1, 6, 9217840), trigger_sum_t=33999437880,
        # UPSTREAM event_camera_py: sum over CD plus trigger times.
        sum_time_all=2885601049874),
}
