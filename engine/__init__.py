"""gdance engine: the score language, scheduler, grain resolution, mixing, rendering and live play."""
