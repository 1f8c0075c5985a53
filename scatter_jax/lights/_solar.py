r"""The sun's position from a date, a local clock time and a place: the NOAA solar-position algorithm.

NOAA's solar calculator (Global Monitoring Laboratory, "General Solar Position Calculations" and its
spreadsheet) evaluates the low-accuracy solar theory of J. Meeus, *Astronomical Algorithms* (2nd ed., 1998,
ch. 25 and 28): the sun's geometric mean longitude and anomaly, the equation of the centre, the apparent
longitude (nutation and aberration in one term), the obliquity of the ecliptic, then the declination $\delta$
and the equation of time $E$. Its stated accuracy is about 0.01° in position and a few seconds in time for
dates between 1800 and 2100 (ΔT, TT − UT ≈ 1 min, is left out, as NOAA does).

From the true solar time the hour angle $H$ follows, and the unit vector toward the sun in local east, north,
up coordinates is

$$\mathbf s = (-\cos\delta\sin H,\; \sin\delta\cos\varphi - \cos\delta\sin\varphi\cos H,\;
               \sin\delta\sin\varphi + \cos\delta\cos\varphi\cos H)$$

($\varphi$ the latitude), which has no singularity at the zenith or at the poles. The direction is the sun's
geometric (unrefracted) one: the renderer's rays travel straight, so refraction (≈ 0.57° at the horizon) is
left out; near the horizon the rendered sun is lower than the one seen.

Everything here is numpy on Python numbers, outside the traced render: a sequence computes each frame's
direction here and passes it to the compiled render as an array.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import re

import numpy as np

from scatter_jax.schema._schema import SceneError

# The defaults of a scene's `time` section: an equinox day at mid-northern latitude, the sun's clock time
# equal to the local mean solar time of the time zone's central meridian (longitude 15° × UTC offset).
DEFAULT_DATE = "2026-03-20"
DEFAULT_LATITUDE_DEG = 45.0

_CLOCK = re.compile(r"^\s*(\d{1,2}):(\d{2})(?::(\d{2}(?:\.\d*)?))?\s*$")


def parse_clock(text, where: str = "time") -> float:
    """Hours after local midnight from `"HH:MM"` or `"HH:MM:SS"` (00:00 … 24:00); `SceneError` naming
    `where` otherwise."""
    if not isinstance(text, str):
        raise SceneError(f"{where}: expected a time \"HH:MM\", got {text!r}")
    match = _CLOCK.match(text)
    if not match:
        raise SceneError(f"{where}: {text!r} is not a time \"HH:MM\" or \"HH:MM:SS\"")
    hours, minutes = int(match.group(1)), int(match.group(2))
    seconds = float(match.group(3) or 0.0)
    if minutes > 59 or seconds >= 60.0:
        raise SceneError(f"{where}: {text!r} has minutes or seconds beyond 59")
    value = hours + minutes / 60.0 + seconds / 3600.0
    if value > 24.0:
        raise SceneError(f"{where}: {text!r} is outside 00:00 … 24:00")
    return value


def format_clock(hours: float) -> str:
    """`"HH:MM"` (or `"HH:MM:SS"` when the seconds are not whole minutes) of hours after midnight."""
    total = int(round(hours * 3600.0))
    h, rest = divmod(total, 3600)
    m, s = divmod(rest, 60)
    return f"{h:02d}:{m:02d}" if s == 0 else f"{h:02d}:{m:02d}:{s:02d}"


def parse_date(text, where: str = "time.date") -> _dt.date:
    """A `datetime.date` from `"YYYY-MM-DD"`; `SceneError` naming `where` otherwise."""
    if not isinstance(text, str):
        raise SceneError(f"{where}: expected a date \"YYYY-MM-DD\", got {text!r}")
    try:
        return _dt.date.fromisoformat(text.strip())
    except ValueError:
        raise SceneError(f"{where}: {text!r} is not a date \"YYYY-MM-DD\"") from None


def julian_day(year, month, day, hours_utc=0.0):
    """Julian Day (days) of a Gregorian calendar date and UT hours (Meeus 1998, ch. 7, Eq. 7.1)."""
    year = np.asarray(year, float)
    month = np.asarray(month, float)
    early = month <= 2
    year = np.where(early, year - 1, year)
    month = np.where(early, month + 12, month)
    a = np.floor(year / 100.0)
    b = 2 - a + np.floor(a / 4.0)
    return (np.floor(365.25 * (year + 4716)) + np.floor(30.6001 * (month + 1)) + day + b - 1524.5
            + np.asarray(hours_utc, float) / 24.0)


@dataclasses.dataclass(frozen=True)
class SolarCoordinates:
    """The sun's coordinates at one or more instants (numpy arrays, degrees unless said)."""

    declination_deg: np.ndarray
    right_ascension_deg: np.ndarray
    apparent_longitude_deg: np.ndarray
    equation_of_time_min: np.ndarray  # apparent − mean solar time, minutes


def solar_coordinates(jd) -> SolarCoordinates:
    """The sun's apparent coordinates at Julian Day(s) `jd` (NOAA / Meeus 1998, Eq. 25.2–25.8 and 28.3)."""
    t = (np.asarray(jd, float) - 2451545.0) / 36525.0  # Julian centuries from J2000.0
    mean_longitude = np.mod(280.46646 + t * (36000.76983 + t * 0.0003032), 360.0)
    anomaly = np.radians(357.52911 + t * (35999.05029 - 0.0001537 * t))
    eccentricity = 0.016708634 - t * (0.000042037 + 0.0000001267 * t)
    centre = (np.sin(anomaly) * (1.914602 - t * (0.004817 + 0.000014 * t))
              + np.sin(2 * anomaly) * (0.019993 - 0.000101 * t) + np.sin(3 * anomaly) * 0.000289)
    omega = np.radians(125.04 - 1934.136 * t)
    longitude = np.radians(mean_longitude + centre - 0.00569 - 0.00478 * np.sin(omega))
    mean_obliquity = 23.0 + (26.0 + (21.448 - t * (46.815 + t * (0.00059 - t * 0.001813))) / 60.0) / 60.0
    obliquity = np.radians(mean_obliquity + 0.00256 * np.cos(omega))
    declination = np.arcsin(np.sin(obliquity) * np.sin(longitude))
    right_ascension = np.mod(np.degrees(np.arctan2(np.cos(obliquity) * np.sin(longitude), np.cos(longitude))),
                             360.0)
    y = np.tan(obliquity / 2.0) ** 2
    l0 = np.radians(mean_longitude)
    e = eccentricity
    equation = (y * np.sin(2 * l0) - 2 * e * np.sin(anomaly) + 4 * e * y * np.sin(anomaly) * np.cos(2 * l0)
                - 0.5 * y * y * np.sin(4 * l0) - 1.25 * e * e * np.sin(2 * anomaly))
    return SolarCoordinates(declination_deg=np.degrees(declination), right_ascension_deg=right_ascension,
                            apparent_longitude_deg=np.degrees(longitude),
                            equation_of_time_min=4.0 * np.degrees(equation))


def sun_enu(date, local_hours, latitude_deg, longitude_deg, utc_offset_h) -> np.ndarray:
    """Unit vector(s) toward the sun in local (east, north, up), shape (..., 3).

    **Arguments:** `date`: a `datetime.date` or `"YYYY-MM-DD"`; `local_hours`: clock hours after local
    midnight (array-like; 24 is the next midnight); `latitude_deg` (north positive), `longitude_deg` (east
    positive), `utc_offset_h`: the clock's offset from UTC (e.g. +1 for CET).
    """
    if isinstance(date, str):
        date = parse_date(date)
    local_hours = np.asarray(local_hours, float)
    hours_utc = local_hours - utc_offset_h
    coordinates = solar_coordinates(julian_day(date.year, date.month, date.day, hours_utc))
    true_solar_min = local_hours * 60.0 + coordinates.equation_of_time_min + 4.0 * longitude_deg \
        - 60.0 * utc_offset_h
    hour_angle = np.radians(true_solar_min / 4.0 - 180.0)
    delta = np.radians(coordinates.declination_deg)
    phi = math.radians(latitude_deg)
    east = -np.cos(delta) * np.sin(hour_angle)
    north = np.sin(delta) * math.cos(phi) - np.cos(delta) * math.sin(phi) * np.cos(hour_angle)
    up = np.sin(delta) * math.sin(phi) + np.cos(delta) * math.cos(phi) * np.cos(hour_angle)
    return np.stack([east, north, up], axis=-1)


def elevation_azimuth_deg(enu) -> tuple[np.ndarray, np.ndarray]:
    """(elevation above the horizon, azimuth clockwise from north) in degrees of unit ENU vector(s)."""
    enu = np.asarray(enu, float)
    elevation = np.degrees(np.arcsin(np.clip(enu[..., 2], -1.0, 1.0)))
    azimuth = np.mod(np.degrees(np.arctan2(enu[..., 0], enu[..., 1])), 360.0)
    return elevation, azimuth


@dataclasses.dataclass(frozen=True)
class SunClock:
    """A scene's `time` section: where and when the sun is computed, and how the scene's axes lie.

    `north` is the scene's horizontal direction of north (default +y, so +x is east and +z up).
    """

    local_hours: float
    date: _dt.date = _dt.date.fromisoformat(DEFAULT_DATE)
    latitude_deg: float = DEFAULT_LATITUDE_DEG
    longitude_deg: float = 0.0
    utc_offset_h: float = 0.0
    north: tuple = (0.0, 1.0, 0.0)

    def basis(self) -> np.ndarray:
        """(3, 3) rows east, north, up in scene coordinates (z up, right-handed)."""
        up = np.array([0.0, 0.0, 1.0])
        north = np.asarray(self.north, float)
        north = north - np.dot(north, up) * up
        north = north / np.linalg.norm(north)
        return np.stack([np.cross(north, up), north, up])

    def to_light(self, local_hours=None) -> np.ndarray:
        """Unit vector(s) toward the sun in scene coordinates at `local_hours` (default: this clock's)."""
        hours = self.local_hours if local_hours is None else local_hours
        enu = sun_enu(self.date, hours, self.latitude_deg, self.longitude_deg, self.utc_offset_h)
        return enu @ self.basis()

    def elevation_deg(self, local_hours=None) -> np.ndarray:
        hours = self.local_hours if local_hours is None else local_hours
        enu = sun_enu(self.date, hours, self.latitude_deg, self.longitude_deg, self.utc_offset_h)
        return elevation_azimuth_deg(enu)[0]


def parse_time_section(s) -> SunClock:
    """A scene's `time` section (a `_schema.Section`) as a `SunClock`; every value checked and normalised."""
    local = parse_clock(s.raw("local"), s.key_path("local"))
    s.normalised["local"] = format_clock(local)
    date_text = s.raw("date", DEFAULT_DATE)
    date = parse_date(date_text, s.key_path("date"))
    s.normalised["date"] = date.isoformat()
    latitude = s.number("latitude_deg", DEFAULT_LATITUDE_DEG, lo=-90.0, hi=90.0)
    offset = s.number("utc_offset_h", 0.0, lo=-14.0, hi=14.0)
    longitude = s.number("longitude_deg", 15.0 * offset, lo=-180.0, hi=180.0)
    north = s.vector3("north", [0.0, 1.0, 0.0], nonzero=True)
    if math.hypot(north[0], north[1]) < 1e-6 * math.hypot(*north):
        raise s.error("north", f"{north} is vertical; north must be a horizontal direction")
    s.finish()
    return SunClock(local_hours=local, date=date, latitude_deg=latitude, longitude_deg=longitude,
                    utc_offset_h=offset, north=tuple(north))


def sun_light_index(lights_document) -> int | None:
    """Index of the first directional light (the sun) in a scene document's `lights` list, or None."""
    if not isinstance(lights_document, list):
        return None
    for i, light in enumerate(lights_document):
        if isinstance(light, dict) and light.get("kind") == "directional":
            return i
    return None


def set_sun_in_document(document: dict, clock: SunClock) -> None:
    """Set the first directional light's `to_light` in a scene document to the sun of `clock`.

    The clock overrides a `to_light` written in the file (so `scatter-render --time` works on any scene).
    """
    index = sun_light_index(document.get("lights"))
    if index is None:
        raise SceneError("time: needs a directional light (the sun) in lights")
    document["lights"][index]["to_light"] = [float(x) for x in clock.to_light()]
