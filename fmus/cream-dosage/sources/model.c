/* Cream machine (paper section 4): a pneumatic dosage cylinder and the rotating sponge.
 *
 * The PLC requests cream as a running total. While requested cream is pending, the
 * cylinder extends at its flow-controlled speed by the stroke that doses it (at most
 * max_stroke_mm, volume = dose_ml_per_mm * stroke), then retracts, refilling from the
 * pressurised container, and repeats until the request is met. The sponge's geared a.c.
 * motor spins up to its nominal 3 rev/s as a first-order lag.
 *
 * Exact for any step: straight-line strokes whose ends are found in closed form, and an
 * exponential for the sponge. A restarted plant starts an instance with the container it
 * had: `start_cream_used_ml` already taken from it.
 */
#include <math.h>

#include "cosim.h"

#define PHASE 0       /* 0 idle, 1 extending, 2 retracting */
#define STROKE 1      /* cylinder extension, mm */
#define TARGET 2      /* stroke of the present extension, mm */
#define DOSED 3       /* dosed before the present extension, ml */
#define LEFT 4        /* container before the present extension, ml */
#define SPONGE 5      /* sponge speed, rev/s */
#define REFILLS 6     /* the last container_refills seen */
#define EPS_ML 1e-9

enum { IDLE = 0, EXTEND = 1, RETRACT = 2 };

static void events(Instance *c) {
    if ((double)I(c, CONTAINER_REFILLS) != W(c, REFILLS)) {
        W(c, REFILLS) = (double)I(c, CONTAINER_REFILLS);
        W(c, LEFT) = R(c, CONTAINER_ML);
    }
}

const char *model_check(Instance *c) {
    if (!(R(c, DOSE_ML_PER_MM) > 0.0)) return "dose_ml_per_mm must be positive";
    if (!(R(c, MAX_STROKE_MM) > 0.0)) return "max_stroke_mm must be positive";
    if (!(R(c, EXTEND_SPEED_MM_PER_S) > 0.0)) return "extend_speed_mm_per_s must be positive";
    if (!(R(c, RETRACT_SPEED_MM_PER_S) > 0.0)) return "retract_speed_mm_per_s must be positive";
    if (!(R(c, CONTAINER_ML) >= 0.0)) return "container_ml must not be negative";
    if (!(R(c, SPONGE_TIME_CONSTANT_S) > 0.0)) return "sponge_time_constant_s must be positive";
    if (!(R(c, START_CREAM_USED_ML) >= 0.0 && R(c, START_CREAM_USED_ML) <= R(c, CONTAINER_ML)))
        return "start_cream_used_ml must lie in [0, container_ml]";
    return 0;
}

void model_initialize(Instance *c) {
    int k;
    for (k = 0; k < N_WORK; k++) W(c, k) = 0.0;
    W(c, LEFT) = R(c, CONTAINER_ML) - R(c, START_CREAM_USED_ML);
    W(c, REFILLS) = (double)I(c, CONTAINER_REFILLS);
}

void model_step(Instance *c, double h) {
    double k = R(c, DOSE_ML_PER_MM), rem = h, target;
    int guard;
    events(c);
    target = B(c, SPONGE_ON) ? R(c, SPONGE_NOMINAL_REV_PER_S) : 0.0;
    W(c, SPONGE) = target + (W(c, SPONGE) - target) * exp(-h / R(c, SPONGE_TIME_CONSTANT_S));
    for (guard = 0; guard < 64 && rem > 0.0; guard++) {
        double x = W(c, STROKE), dt, t_ev;
        if (W(c, PHASE) == IDLE) {
            double pending = R(c, DOSE_REQUEST_ML) - W(c, DOSED), s;
            if (pending <= EPS_ML || W(c, LEFT) <= EPS_ML) break;
            s = pending / k;
            if (s > R(c, MAX_STROKE_MM)) s = R(c, MAX_STROKE_MM);
            if (s > W(c, LEFT) / k) s = W(c, LEFT) / k;
            W(c, TARGET) = s;
            W(c, PHASE) = EXTEND;
        } else if (W(c, PHASE) == EXTEND) {
            t_ev = (W(c, TARGET) - x) / R(c, EXTEND_SPEED_MM_PER_S);
            dt = t_ev < rem ? t_ev : rem;
            if (t_ev <= rem) {
                W(c, DOSED) += k * W(c, TARGET);
                W(c, LEFT) -= k * W(c, TARGET);
                W(c, STROKE) = W(c, TARGET);
                W(c, PHASE) = RETRACT;
            } else {
                W(c, STROKE) = x + R(c, EXTEND_SPEED_MM_PER_S) * dt;
            }
            rem -= dt;
        } else {
            t_ev = x / R(c, RETRACT_SPEED_MM_PER_S);
            dt = t_ev < rem ? t_ev : rem;
            if (t_ev <= rem) {
                W(c, STROKE) = 0.0;
                W(c, PHASE) = IDLE;
            } else {
                W(c, STROKE) = x - R(c, RETRACT_SPEED_MM_PER_S) * dt;
            }
            rem -= dt;
        }
    }
}

void model_outputs(Instance *c) {
    double k = R(c, DOSE_ML_PER_MM), in_stroke, left;
    events(c);
    in_stroke = W(c, PHASE) == EXTEND ? k * W(c, STROKE) : 0.0;
    left = W(c, LEFT) - in_stroke;
    R(c, STROKE_MM) = W(c, STROKE);
    R(c, DOSED_ML) = W(c, DOSED) + in_stroke;
    R(c, CREAM_LEFT_ML) = left > 0.0 ? left : 0.0;
    R(c, SPONGE_REV_PER_S) = W(c, SPONGE);
    B(c, DOSING) = (W(c, PHASE) != IDLE ||
                    (R(c, DOSE_REQUEST_ML) - W(c, DOSED) > EPS_ML && W(c, LEFT) > EPS_ML)) ? fmi2True : fmi2False;
    B(c, CONTAINER_EMPTY) = left <= EPS_ML ? fmi2True : fmi2False;
}
