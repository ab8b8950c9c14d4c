/* Drying of the polishing cream or the spray solvent on the shoes in the storages.
 *
 * A fresh coat dries as a first-order process, dryness d = 1 - exp(-t / tau), where tau
 * makes d reach dry_threshold after the nominal time (about 10 minutes, paper section 2)
 * at the reference air. The speed scales with the vapour-pressure deficit of the air,
 *     f = p_sat(T) (1 - RH) / (p_sat(T_ref) (1 - RH_ref)),
 * p_sat by the Magnus formula: warmer or drier air dries faster, saturated air not at all.
 * Exact for any step. A change of a storage's `applications` counter starts a fresh wet
 * coat; `coat` 0 means the storage is empty. A restarted plant starts an instance from its
 * shoes' state: `storage[i].start_dryness` with the storage's coat given as a start input.
 */
#include <math.h>

#include "cosim.h"

#define N_STORAGE 18

static double p_sat_hpa(double t_c) { return 6.1094 * exp(17.625 * t_c / (t_c + 243.04)); }

static double clamp01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }

static double rate_factor(Instance *c) {
    double ref = p_sat_hpa(R(c, REFERENCE_TEMPERATURE_C)) * (1.0 - clamp01(R(c, REFERENCE_HUMIDITY)));
    double now = p_sat_hpa(R(c, AIR_TEMPERATURE_C)) * (1.0 - clamp01(R(c, AIR_HUMIDITY)));
    return now / ref;
}

static void events(Instance *c) {
    int s;
    for (s = 0; s < N_STORAGE; s++) {
        double seen = W(c, s), now = (double)c->v.i[I_STORAGE_APPLICATIONS + s];
        if (now != seen || c->v.i[I_STORAGE_COAT + s] == 0) c->v.r[R_STORAGE_DRYNESS + s] = 0.0;
        W(c, s) = now;
    }
}

const char *model_check(Instance *c) {
    int s;
    if (!(R(c, CREAM_NOMINAL_S) > 0.0)) return "cream_nominal_s must be positive";
    if (!(R(c, SOLVENT_NOMINAL_S) > 0.0)) return "solvent_nominal_s must be positive";
    if (!(R(c, DRY_THRESHOLD) > 0.0 && R(c, DRY_THRESHOLD) < 1.0)) return "dry_threshold must lie in (0, 1)";
    if (!(R(c, REFERENCE_HUMIDITY) >= 0.0 && R(c, REFERENCE_HUMIDITY) < 1.0))
        return "reference_humidity must lie in [0, 1)";
    if (!(R(c, REFERENCE_TEMPERATURE_C) > -40.0 && R(c, REFERENCE_TEMPERATURE_C) < 100.0))
        return "reference_temperature_c must lie in (-40, 100)";
    for (s = 0; s < N_STORAGE; s++)
        if (!(c->v.r[R_STORAGE_START_DRYNESS + s] >= 0.0 && c->v.r[R_STORAGE_START_DRYNESS + s] <= 1.0))
            return "storage[i].start_dryness must lie in [0, 1]";
    return 0;
}

void model_initialize(Instance *c) {
    int s;
    for (s = 0; s < N_STORAGE; s++) {
        W(c, s) = (double)c->v.i[I_STORAGE_APPLICATIONS + s];
        c->v.r[R_STORAGE_DRYNESS + s] = c->v.i[I_STORAGE_COAT + s] == 0 ? 0.0 : c->v.r[R_STORAGE_START_DRYNESS + s];
    }
}

void model_step(Instance *c, double h) {
    double lam = -log(1.0 - R(c, DRY_THRESHOLD)) * rate_factor(c);
    double keep_cream = exp(-h * lam / R(c, CREAM_NOMINAL_S));
    double keep_solvent = exp(-h * lam / R(c, SOLVENT_NOMINAL_S));
    int s;
    events(c);
    for (s = 0; s < N_STORAGE; s++) {
        int coat = c->v.i[I_STORAGE_COAT + s];
        double *d = &c->v.r[R_STORAGE_DRYNESS + s];
        if (coat == 0) continue;
        *d = 1.0 - (1.0 - *d) * (coat == 2 ? keep_solvent : keep_cream);
    }
}

void model_outputs(Instance *c) {
    int s;
    events(c);
    R(c, RATE_FACTOR) = rate_factor(c);
    for (s = 0; s < N_STORAGE; s++)
        c->v.b[B_STORAGE_DRY + s] = (c->v.i[I_STORAGE_COAT + s] != 0 &&
                                     c->v.r[R_STORAGE_DRYNESS + s] >= R(c, DRY_THRESHOLD)) ? fmi2True : fmi2False;
}
