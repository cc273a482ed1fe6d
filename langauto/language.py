"""The instruction vocabulary: LMDrive's 65 instruction ids in their families, 8 paraphrases each.

Paraphrases run from formal to terse. Slots: ``{dir}`` left/right, ``{act}`` turn left / turn
right / go straight, ``{x}`` metres (always a real number when rendered, never a placeholder),
``{n}`` an exit ordinal, ``{road}`` road/highway. The same text serves training and evaluation.
"""

from __future__ import annotations

import random

ORDINAL = {1: "first", 2: "second", 3: "third", 4: "fourth"}
ACT = {"LEFT": "turn left", "RIGHT": "turn right", "STRAIGHT": "go straight"}

TEMPLATES: dict[str, tuple[str, ...]] = {
    "Turn-01": ("Please turn {dir} at the next opportunity.", "You will need to make a {dir} turn shortly.",
                "Prepare to turn {dir}.", "Make a {dir} turn ahead.", "Take the next {dir}.", "Turn {dir} ahead.",
                "Go {dir} up ahead.", "Turn {dir}."),
    "Turn-01d": ("In {x} metres, please turn {dir}.", "After {x} metres, make a {dir} turn.",
                 "Continue for {x} metres, then turn {dir}.", "Turn {dir} in {x} metres.",
                 "Drive on for {x} metres and turn {dir}.", "{x} metres ahead, turn {dir}.", "In {x} m, go {dir}.",
                 "{x} m, then {dir}."),
    "Turn-02": ("At the next intersection, please {act}.", "When you reach the next intersection, {act}.",
                "Please {act} at the upcoming intersection.", "At the coming crossroads, {act}.",
                "You should {act} at the next junction.", "{Act} at the intersection ahead.",
                "Next intersection: {act}.", "Intersection ahead, {act}."),
    "Turn-02d": ("In {x} metres, at the intersection, please {act}.", "After {x} metres you reach an intersection; "
                 "{act} there.", "{Act} at the intersection in {x} metres.", "The intersection is {x} metres ahead: "
                 "{act}.", "Drive {x} metres to the intersection and {act}.", "In {x} metres, {act} at the junction.",
                 "Intersection in {x} m: {act}.", "{x} m, intersection, {act}."),
    "Turn-03": ("At the next traffic light, please {act}.", "When you get to the next set of lights, {act}.",
                "Please {act} at the upcoming traffic light.", "At the signals ahead, {act}.",
                "You should {act} at the next light.", "{Act} at the traffic light.", "Next light: {act}.",
                "Lights ahead, {act}."),
    "Turn-03d": ("In {x} metres, at the traffic light, please {act}.", "After {x} metres you reach the lights; "
                 "{act} there.", "{Act} at the traffic light in {x} metres.", "The traffic light is {x} metres "
                 "ahead: {act}.", "Drive {x} metres to the lights and {act}.", "In {x} metres, {act} at the signal.",
                 "Light in {x} m: {act}.", "{x} m, lights, {act}."),
    "Turn-04": ("At the next T-junction, please {act}.", "When you get to the T-junction, {act}.",
                "Please {act} at the upcoming T-junction.", "At the T-intersection ahead, {act}.",
                "You should {act} where the road meets the T-junction.", "{Act} at the T-junction.",
                "Next T-junction: {act}.", "T-junction ahead, {act}."),
    "Turn-04d": ("In {x} metres, at the T-junction, please {act}.", "After {x} metres you reach a T-junction; "
                 "{act} there.", "{Act} at the T-junction in {x} metres.", "The T-junction is {x} metres ahead: "
                 "{act}.", "Drive {x} metres to the T-junction and {act}.", "In {x} metres, {act} at the T.",
                 "T-junction in {x} m: {act}.", "{x} m, T-junction, {act}."),
    "Turn-05": ("At the roundabout, please take the {n} exit.", "Enter the roundabout and leave it at the {n} exit.",
                "Please use the {n} exit of the roundabout.", "Go around the roundabout and take the {n} exit.",
                "At the roundabout ahead, exit at the {n}.", "Take the {n} exit at the roundabout.",
                "Roundabout ahead: {n} exit.", "Roundabout, {n} exit."),
    "Turn-06": ("Please {act}, and then {act2}.", "First {act}, and after that {act2}.",
                "You will {act} and shortly afterwards {act2}.", "{Act} at the next junction, then {act2} at the one "
                "after.", "Two manoeuvres ahead: {act}, then {act2}.", "{Act}; after that, {act2}.",
                "{Act}, then {act2}.", "{Act} then {act2}."),
    "Follow-01": ("Please change to the {dir} lane.", "You should move over into the {dir} lane.",
                  "Merge into the {dir} lane when it is safe.", "Switch to the {dir} lane.",
                  "Get into the {dir}-hand lane.", "Change lanes to the {dir}.", "Move {dir} one lane.",
                  "{Dir} lane, please."),
    "Follow-01d": ("In {x} metres, please change to the {dir} lane.", "Within the next {x} metres, move into the "
                   "{dir} lane.", "Merge into the {dir} lane in {x} metres.", "Switch to the {dir} lane within {x} "
                   "metres.", "Over the next {x} metres, get into the {dir} lane.", "Change to the {dir} lane in {x} "
                   "metres.", "{Dir} lane within {x} m.", "{x} m: {dir} lane."),
    "Follow-02": ("Please follow this {road}.", "Keep following the {road} you are on.", "Stay on this {road}.",
                  "Continue along the {road}.", "Carry on along this {road}.", "Follow the {road} ahead.",
                  "Keep to this {road}.", "Follow the {road}."),
    "Follow-02d": ("Please follow this {road} for {x} metres.", "Keep following the {road} for {x} metres.",
                   "Stay on this {road} for the next {x} metres.", "Continue along the {road} for {x} metres.",
                   "Carry on along this {road} for {x} metres.", "Follow the {road} for {x} metres.",
                   "{x} metres along this {road}.", "Follow the {road}, {x} m."),
    "Follow-03": ("Please keep going straight{until}.", "Continue straight ahead{until}.", "Keep straight on{until}.",
                  "Go straight{until}.", "Drive straight ahead{until}.", "Stay straight{until}.",
                  "Head straight on{until}.", "Straight on{until}."),
    "Follow-03d": ("Please keep going straight for {x} metres.", "Continue straight ahead for {x} metres.",
                   "Keep straight on for the next {x} metres.", "Go straight for {x} metres.",
                   "Drive straight ahead for {x} metres.", "Stay straight for {x} metres.",
                   "Straight on for {x} m.", "{x} m straight."),
    "Follow-04": ("Please {hw} the highway.", "Take the ramp and {hw} the highway.", "You should {hw} the highway "
                  "here.", "Use the ramp to {hw} the highway.", "Get ready to {hw} the highway.", "{Hw} the highway.",
                  "Ramp ahead: {hw} the highway.", "{Hw} highway."),
    "Follow-04d": ("In {x} metres, please {hw} the highway.", "After {x} metres, take the ramp and {hw} the "
                   "highway.", "{Hw} the highway in {x} metres.", "The ramp is {x} metres ahead: {hw} the highway.",
                   "Drive {x} metres and {hw} the highway.", "In {x} metres, use the ramp to {hw} the highway.",
                   "{Hw} the highway in {x} m.", "{x} m, {hw} highway."),
}

NOTICES: dict[int, tuple[str, ...]] = {
    50: ("Please watch out for the pedestrians ahead.", "There are pedestrians ahead; be careful.",
         "Pedestrians are crossing ahead.", "Mind the people on the road ahead.", "Look out, pedestrians ahead.",
         "Careful, someone is walking into the road.", "Pedestrians ahead.", "Watch for pedestrians."),
    51: ("Please watch out for the cyclist ahead.", "There is a bicycle ahead; give it room.",
         "A cyclist is crossing ahead.", "Mind the bike in front of you.", "Look out, bicycle ahead.",
         "Careful, a cyclist is on the road.", "Bicycle ahead.", "Watch for the cyclist."),
    52: ("Please be ready: the vehicle ahead is stopping abruptly.", "The car in front is braking hard.",
         "Abrupt stop ahead; slow down.", "Traffic ahead is stopping suddenly.", "Look out, sudden braking ahead.",
         "Careful, the leader is stopping.", "Abrupt stop ahead.", "Brake, stop ahead."),
    53: ("Please watch out: a vehicle from the left is running the red light.", "A car on the left is going through "
         "its red light.", "Red-light runner approaching from the left.", "Mind the vehicle from the left; it will "
         "not stop.", "Look out left, red-light runner.", "Careful, a car from the left ignores its light.",
         "Red-light runner, left.", "Runner from the left."),
    54: ("Please watch out: a vehicle ahead is running the red light.", "A car ahead is going through its red "
         "light.", "Red-light runner crossing ahead.", "Mind the vehicle crossing ahead; it will not stop.",
         "Look out, red-light runner ahead.", "Careful, a car ahead ignores its light.", "Red-light runner ahead.",
         "Runner ahead."),
    55: ("Please slow down, the road ahead is rough.", "The road surface ahead is uneven.", "Rough road ahead.",
         "Mind the bumps ahead.", "Bumpy stretch coming up.", "Careful, poor road surface ahead.", "Rough road.",
         "Bumps ahead."),
    56: ("Please be aware that you are entering a tunnel.", "A tunnel lies ahead; light will change.",
         "You are about to enter a tunnel.", "Tunnel coming up.", "Entering the tunnel now.", "Mind the tunnel ahead.",
         "Tunnel ahead.", "Tunnel."),
    57: ("Please note that the traffic light has turned red.", "The light ahead just turned red.",
         "The signal is now red.", "Red light ahead, prepare to stop.", "The light changed to red.",
         "Careful, the light is red.", "Light is red.", "Red light."),
    58: ("Please note that the traffic light has turned green.", "The light ahead just turned green.",
         "The signal is now green.", "Green light ahead, you may go.", "The light changed to green.",
         "The light is green now.", "Light is green.", "Green light."),
    59: ("Please note that the traffic light has turned yellow.", "The light ahead just turned yellow.",
         "The signal is now amber.", "Yellow light ahead, prepare to stop.", "The light changed to yellow.",
         "Careful, the light is yellow.", "Light is yellow.", "Yellow light."),
}
OTHER: dict[int, tuple[str, ...]] = {
    60: ("Please start driving.", "You may set off now.", "Start moving along the road.", "Begin driving.",
         "Pull away when ready.", "Let's get going.", "Start driving.", "Go."),
    61: ("Please slow down.", "Reduce your speed.", "Ease off a little.", "Drive more slowly.", "Take it slower.",
         "Slow it down.", "Slower.", "Slow down."),
    62: ("Please stop the car.", "Come to a stop.", "Bring the vehicle to a halt.", "Stop here.", "Pull up now.",
         "Halt the car.", "Stop.", "Halt."),
    63: ("Please drive freely for a while.", "Drive as you like for now.", "No instructions for now, drive freely.",
         "Just follow the traffic.", "Drive on freely.", "Carry on freely.", "Drive freely.", "Free driving."),
    64: ("Please drive to the point {x} metres ahead and {y} metres to your {dir}.", "Head for a point {x} metres "
         "ahead, {y} metres {dir}.", "Your target is {x} metres ahead and {y} metres to the {dir}.",
         "Go to the spot {x} m ahead, {y} m {dir}.", "Navigate to {x} metres ahead, {y} metres {dir}.",
         "Aim for {x} m forward, {y} m {dir}.", "Point: {x} m ahead, {y} m {dir}.", "{x} m ahead, {y} m {dir}."),
}

# family name -> first instruction id; the id adds the variant index (e.g. left/right/straight)
FAMILY_IDS = {"Turn-01": 0, "Turn-01d": 2, "Turn-02": 4, "Turn-02d": 7, "Turn-03": 10, "Turn-03d": 13,
              "Turn-04": 16, "Turn-04d": 19, "Turn-05": 22, "Turn-06": 25, "Follow-01": 34, "Follow-01d": 36,
              "Follow-02": 38, "Follow-02d": 40, "Follow-03": 42, "Follow-03d": 44, "Follow-04": 46,
              "Follow-04d": 48}
NOTICE_IDS = {"pedestrian": 50, "bicycle": 51, "abrupt_stop": 52, "runner_left": 53, "runner_ahead": 54,
              "rough_road": 55, "tunnel": 56, "light_red": 57, "light_green": 58, "light_yellow": 59}
OTHER_IDS = {"start": 60, "slow_down": 61, "stop": 62, "drive_freely": 63, "navigation_point": 64}
VARIANT = {"LEFT": 0, "RIGHT": 1, "STRAIGHT": 2}


def _cap(s: str) -> str:
    return s[:1].upper() + s[1:]


def render(template: str, **slots) -> str:
    """Fill a template; capitalised slot names ({Act}) give capitalised values."""
    values = dict(slots)
    values.update({_cap(k): _cap(str(v)) for k, v in slots.items()})
    text = template.format(**values)
    return _cap(text)


def phrase(family: str, rng: random.Random, **slots) -> tuple[int, str]:
    """(instruction id, text) of one paraphrase of ``family`` drawn from ``rng``."""
    template = rng.choice(TEMPLATES[family])
    variant = 0
    if "act" in slots and family != "Turn-06":
        variant = VARIANT[slots.pop("option")] if "option" in slots else 0
    elif "dir" in slots and family.startswith(("Turn-01", "Follow-01")):
        variant = 0 if slots["dir"] == "left" else 1
    elif family == "Turn-05":
        variant = min(slots["k"], 3) - 1
    elif family == "Turn-06":
        variant = 3 * VARIANT[slots.pop("option")] + VARIANT[slots.pop("option2")]
    elif family.startswith("Follow-02"):
        variant = 0 if slots["road"] == "road" else 1
    elif family.startswith("Follow-03"):
        variant = 0 if not slots.get("until") else 1
    elif family.startswith("Follow-04"):
        variant = 0 if slots["hw"] == "enter" else 1
    slots.pop("option", None)
    return FAMILY_IDS[family] + variant, render(template, **slots)


def notice(kind: str, rng: random.Random) -> tuple[int, str]:
    nid = NOTICE_IDS[kind]
    return nid, rng.choice(NOTICES[nid])


def other(kind: str, rng: random.Random, **slots) -> tuple[int, str]:
    oid = OTHER_IDS[kind]
    return oid, render(rng.choice(OTHER[oid]), **slots)
