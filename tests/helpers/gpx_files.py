"""GPX test files written by hand: the header, a track point (phone-app extensions), a track."""
from __future__ import annotations

HEAD = '<?xml version="1.0" encoding="UTF-8"?>\n<gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1">\n'


def pt(lat, lon, time, h, pdop=None, speed=None, course=None, ele=False):
    extra = (f"<pdop>{pdop}</pdop>" if pdop is not None else "") + \
            (f"<courseDeg>{course}</courseDeg>" if course is not None else "") + \
            (f"<speedMetric>{speed}</speedMetric>" if speed is not None else "")
    hh = f"<ele>{h}</ele>" if ele else f"<geoidheight>{h}</geoidheight>"
    return f'<trkpt lat="{lat}" lon="{lon}">{hh}<time>{time}</time>{extra}</trkpt>\n'


def trk(name, kind, pts):
    return f"<trk><name>{name}</name><number>1</number><type>{kind}</type><trkseg>\n{''.join(pts)}</trkseg></trk>\n"
