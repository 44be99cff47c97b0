"""The bench's reference controllers: ``speed`` (Espina et al.'s anti-windup speed PIs) and ``current``
(Ghoshal and John's PI and PR phase-current laws, in floating or fixed point)."""
