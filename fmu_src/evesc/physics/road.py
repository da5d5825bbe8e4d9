"""Road and environment: friction at a point of the road, aerodynamic drag, rolling resistance."""

from __future__ import annotations

from .parameters import RoadParams


def _sliding_for(peak: float, sliding: float, road: RoadParams) -> float:
    """A sliding value of 0 means: keep the base surface's sliding/peak ratio."""
    return sliding if sliding > 0.0 else peak * road.mu_sliding / road.mu


def friction_at(road: RoadParams, x: float, y: float) -> tuple[float, float]:
    """(peak, sliding) friction at road coordinates (x, y); patches win over the split."""
    if road.patch_mu > 0.0 and road.patch_x_start <= x < road.patch_x_end:
        return road.patch_mu, _sliding_for(road.patch_mu, road.patch_mu_sliding, road)
    if road.split_mu > 0.0 and y < road.split_y:
        return road.split_mu, _sliding_for(road.split_mu, road.split_mu_sliding, road)
    return road.mu, road.mu_sliding


def aero_drag(vx: float, wind_speed: float, drag_coefficient: float, frontal_area: float,
              air_density: float) -> float:
    """Drag force (N) opposing the air speed vx + headwind: 0.5 rho C_d A v_air |v_air|."""
    v_air = vx + wind_speed
    return 0.5 * air_density * drag_coefficient * frontal_area * v_air * abs(v_air)


def rolling_resistance(rolling_speed: float, normal_load: float, coefficient: float, fade_speed: float) -> float:
    """Rolling resistance (N) of one wheel opposing its rolling (rolling_speed = r_eff w); it fades linearly below
    fade_speed, so a wheel at rest, or locked and sliding, feels none."""
    direction = max(-1.0, min(1.0, rolling_speed / fade_speed))
    return coefficient * normal_load * direction
