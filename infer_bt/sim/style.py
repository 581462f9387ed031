"""Visual styles: palettes and textures that make worlds look different without changing their geometry.

Training and calibration use the *familiar* styles; ``office`` and ``garden`` are *novel* (test-only), in the spirit
of the paper's "novel office and garden environments".
"""

from __future__ import annotations

from dataclasses import dataclass

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Style:
    """Colours and texture parameters of one look.

    Attributes:
        name: the style's name, as missions and ``collect --style`` refer to it.
        novel: True for styles kept out of training and calibration.
        sky_top, sky_horizon: sky gradient ends.
        fog: colour distant surfaces fade to; ``fog_m`` is the e-folding distance.
        tile_a, tile_b, tile_m: indoor floor checker colours and tile size (metres).
        paving: plaza ground colour; grass, grass_noise: park ground colour and its texture amplitude.
        path: the painted path strip along the route centreline.
        walls: corridor wall panel palette; facades: plaza building palette; door: door panels.
        clutter: boxes, tables, chairs; pillar, trunk, hedge, bench: those objects.
        shirts, trousers, skin: pedestrian palettes.
    """

    name: str
    novel: bool
    sky_top: RGB
    sky_horizon: RGB
    fog: RGB
    fog_m: float
    tile_a: RGB
    tile_b: RGB
    tile_m: float
    paving: RGB
    grass: RGB
    grass_noise: float
    path: RGB
    walls: tuple[RGB, ...]
    facades: tuple[RGB, ...]
    door: RGB
    baseboard: RGB
    clutter: tuple[RGB, ...]
    pillar: RGB
    trunk: RGB
    hedge: RGB
    bench: RGB
    shirts: tuple[RGB, ...]
    trousers: tuple[RGB, ...]
    skin: tuple[RGB, ...]


_PEOPLE = dict(
    shirts=((196, 64, 60), (60, 120, 196), (230, 200, 80), (90, 170, 90), (240, 240, 240), (150, 80, 170)),
    trousers=((60, 80, 140), (150, 130, 100), (95, 95, 105), (45, 50, 70), (120, 60, 50)),
    skin=((238, 190, 150), (200, 150, 110), (140, 95, 65)),
)

STYLES: dict[str, Style] = {
    s.name: s
    for s in (
        Style(
            name="campus",
            novel=False,
            sky_top=(110, 160, 225),
            sky_horizon=(185, 210, 240),
            fog=(190, 205, 225),
            fog_m=28.0,
            tile_a=(170, 170, 165),
            tile_b=(150, 150, 148),
            tile_m=0.8,
            paving=(165, 160, 150),
            grass=(80, 150, 60),
            grass_noise=22.0,
            path=(215, 185, 90),
            walls=((215, 170, 190), (120, 210, 130), (180, 110, 130), (200, 200, 200), (110, 190, 200)),
            facades=((210, 200, 150), (150, 200, 190), (200, 160, 120)),
            door=(120, 80, 60),
            baseboard=(90, 80, 80),
            clutter=((90, 150, 220), (180, 90, 200), (220, 120, 120), (220, 220, 120)),
            pillar=(190, 190, 200),
            trunk=(120, 95, 70),
            hedge=(60, 110, 50),
            bench=(150, 110, 70),
            **_PEOPLE,
        ),
        Style(
            name="campus_dusk",
            novel=False,
            sky_top=(90, 110, 170),
            sky_horizon=(220, 170, 140),
            fog=(200, 170, 160),
            fog_m=24.0,
            tile_a=(160, 155, 150),
            tile_b=(140, 135, 132),
            tile_m=0.6,
            paving=(150, 145, 140),
            grass=(70, 130, 60),
            grass_noise=20.0,
            path=(205, 170, 85),
            walls=((200, 150, 170), (110, 190, 120), (170, 100, 120), (185, 185, 190), (100, 170, 185)),
            facades=((200, 185, 140), (140, 185, 175), (190, 150, 115)),
            door=(110, 70, 55),
            baseboard=(80, 70, 70),
            clutter=((80, 140, 200), (170, 80, 190), (210, 110, 110), (210, 210, 110)),
            pillar=(175, 175, 185),
            trunk=(110, 85, 65),
            hedge=(55, 100, 45),
            bench=(140, 100, 65),
            **_PEOPLE,
        ),
        Style(
            name="office",
            novel=True,
            sky_top=(150, 160, 170),
            sky_horizon=(200, 205, 210),
            fog=(200, 200, 205),
            fog_m=22.0,
            tile_a=(80, 90, 120),
            tile_b=(70, 80, 110),
            tile_m=0.5,
            paving=(120, 120, 130),
            grass=(100, 140, 90),
            grass_noise=10.0,
            path=(230, 230, 230),
            walls=((235, 235, 230), (210, 215, 220), (180, 190, 200)),
            facades=((200, 200, 205), (170, 175, 185)),
            door=(60, 60, 70),
            baseboard=(50, 50, 55),
            clutter=((60, 60, 60), (140, 140, 140), (200, 60, 40)),
            pillar=(230, 230, 230),
            trunk=(90, 90, 90),
            hedge=(80, 120, 80),
            bench=(60, 60, 70),
            **_PEOPLE,
        ),
        Style(
            name="garden",
            novel=True,
            sky_top=(70, 130, 210),
            sky_horizon=(160, 200, 235),
            fog=(170, 200, 225),
            fog_m=32.0,
            tile_a=(180, 150, 120),
            tile_b=(160, 130, 100),
            tile_m=1.0,
            paving=(180, 140, 110),
            grass=(120, 170, 40),
            grass_noise=35.0,
            path=(170, 90, 70),
            walls=((230, 200, 160), (200, 170, 130)),
            facades=((230, 210, 170), (190, 160, 120)),
            door=(60, 100, 60),
            baseboard=(100, 80, 60),
            clutter=((200, 180, 60), (220, 140, 60)),
            pillar=(200, 190, 170),
            trunk=(80, 60, 45),
            hedge=(40, 90, 30),
            bench=(100, 60, 40),
            **_PEOPLE,
        ),
    )
}

FAMILIAR_STYLES = tuple(n for n, s in STYLES.items() if not s.novel)
NOVEL_STYLES = tuple(n for n, s in STYLES.items() if s.novel)

# Injected failures draw in colours no nominal world uses, so they are new to the policy by construction.
BARRIER_COLOURS: tuple[RGB, RGB, RGB] = ((230, 60, 40), (245, 245, 245), (230, 60, 40))


def get_style(name: str) -> Style:
    """Look a style up by name.

    Raises:
        KeyError: with the list of known styles.
    """
    try:
        return STYLES[name]
    except KeyError:
        raise KeyError(f"unknown style {name!r}; known: {', '.join(STYLES)}") from None
