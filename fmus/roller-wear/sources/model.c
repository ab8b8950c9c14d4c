/* Roller wear and the wax unit (paper section 4).
 *
 * The felt loses radius in proportion to the work dissipated in its contact:
 *     r = max(r_core, r_new - wear_rate * W),   dW/dt = P_contact.
 * The wax unit's stepper pushes the wax stick against the roller at a constant speed
 * until it has fed what the PLC commanded (a running total); the unit's sensors report
 * the felt radius and the wax left on the stick. A change of `wax_refills` loads a new
 * stick. Both are exact for any step: the work is a sum, the feed a clipped line.
 * A restarted plant starts an instance from its roller's state: `start_wear_mm` of radius
 * already worn off and `start_wax_fed_mm` already fed from the present stick.
 */
#include <math.h>

#include "cosim.h"

#define WORK_J 0      /* contact work since the roller was new */
#define FED_MM 1      /* stick fed on the present stick */
#define BASE_MM 2     /* the command total when the present stick was loaded */
#define REFILLS 3     /* the last wax_refills seen */

static double target_mm(Instance *c) {
    double t = R(c, WAX_FEED_COMMAND_MM) - W(c, BASE_MM), l = R(c, STICK_LENGTH_MM);
    return t < 0.0 ? 0.0 : (t > l ? l : t);
}

static void events(Instance *c) {
    if ((double)I(c, WAX_REFILLS) != W(c, REFILLS)) {
        W(c, REFILLS) = (double)I(c, WAX_REFILLS);
        W(c, FED_MM) = 0.0;
        W(c, BASE_MM) = R(c, WAX_FEED_COMMAND_MM);
    }
}

const char *model_check(Instance *c) {
    if (!(R(c, INITIAL_RADIUS_MM) > R(c, CORE_RADIUS_MM))) return "initial_radius_mm must exceed core_radius_mm";
    if (!(R(c, CORE_RADIUS_MM) >= 0.0)) return "core_radius_mm must not be negative";
    if (!(R(c, WEAR_RATE_MM_PER_KJ) >= 0.0)) return "wear_rate_mm_per_kj must not be negative";
    if (!(R(c, STICK_LENGTH_MM) > 0.0)) return "stick_length_mm must be positive";
    if (!(R(c, STEPPER_SPEED_MM_PER_S) > 0.0)) return "stepper_speed_mm_per_s must be positive";
    if (!(R(c, STEPS_PER_MM) > 0.0)) return "steps_per_mm must be positive";
    if (!(fabs(R(c, START_WEAR_MM)) < 1e9)) return "start_wear_mm must be a finite number";
    if (!(R(c, START_WAX_FED_MM) >= 0.0 && R(c, START_WAX_FED_MM) <= R(c, STICK_LENGTH_MM)))
        return "start_wax_fed_mm must lie in [0, stick_length_mm]";
    return 0;
}

void model_initialize(Instance *c) {
    W(c, WORK_J) = 0.0;
    W(c, FED_MM) = R(c, START_WAX_FED_MM);
    W(c, BASE_MM) = -R(c, START_WAX_FED_MM); /* a start value of the command is fed too */
    W(c, REFILLS) = (double)I(c, WAX_REFILLS);
}

void model_step(Instance *c, double h) {
    double p = R(c, CONTACT_POWER_W), target, fed;
    events(c);
    if (p > 0.0) W(c, WORK_J) += p * h;
    target = target_mm(c);
    fed = W(c, FED_MM);
    if (fed < target) {
        fed += R(c, STEPPER_SPEED_MM_PER_S) * h;
        W(c, FED_MM) = fed > target ? target : fed;
    }
}

void model_outputs(Instance *c) {
    double r, fed, left;
    events(c);
    r = R(c, INITIAL_RADIUS_MM) - R(c, START_WEAR_MM) - R(c, WEAR_RATE_MM_PER_KJ) * W(c, WORK_J) / 1000.0;
    fed = W(c, FED_MM);
    left = R(c, STICK_LENGTH_MM) - fed;
    R(c, RADIUS_MM) = r > R(c, CORE_RADIUS_MM) ? r : R(c, CORE_RADIUS_MM);
    R(c, WAX_LEFT_MM) = left;
    R(c, WAX_FED_MM) = fed;
    R(c, CONTACT_WORK_KJ) = W(c, WORK_J) / 1000.0;
    I(c, STEPPER_STEPS) = (fmi2Integer)floor(fed * R(c, STEPS_PER_MM) + 1e-9);
    B(c, WAX_EMPTY) = left <= 1e-9 ? fmi2True : fmi2False;
    B(c, FEEDING) = fed < target_mm(c) - 1e-12 ? fmi2True : fmi2False;
}
