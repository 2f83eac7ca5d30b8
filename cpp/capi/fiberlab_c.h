/* fiberlab's C ABI: the header-only C++ models behind opaque handles (docs/cpp.md).
 * Directions are arrays of n rows (x, y, z) in fiberlab's fiber frame, double precision; the
 * model computes in double or float (``single``). Every call returns 0 on success and a negative
 * status on failure (FL_BAD_ARGUMENT: the message is in ``err``). */
#ifndef FIBERLAB_C_H
#define FIBERLAB_C_H
#ifdef __cplusplus
extern "C" {
#endif

typedef struct fl_model fl_model;

enum { FL_OK = 0, FL_BAD_ARGUMENT = -1, FL_INTERNAL = -2 };

/* model: "chiang2016", "deon2011", "nonsep" or "fiberlab2026"; mu_a: 3 values; options: "" or
 * "key=value,..." (chiang2016: beta_m, beta_n, n_nodes; deon2011 / nonsep: n_nodes, max_order;
 * fiberlab2026: table=<file of fiberlab.cpp.export_tables>, required). */
int fl_create(const char* model, double eta, double beta, double alpha, const double* mu_a, const char* options,
              int single, fl_model** out, char* err, int err_len);
void fl_destroy(fl_model* m);
int fl_sample_dimensions(const fl_model* m);
/* "max_order", "n_nodes", "table_cells", "beta_m", "beta_n" */
int fl_info(const fl_model* m, const char* key, double* value);
int fl_eval(const fl_model* m, long n, const double* wi, const double* wo, double* S /* n x 3 */);
int fl_pdf(const fl_model* m, long n, const double* wi, const double* wo, double* pdf /* n */);
int fl_sample(const fl_model* m, long n, const double* wi, const double* u /* n x dims */, double* wo,
              double* weight /* n x 3 */, double* pdf);
/* Seconds for n evals (what = 0) or n samples (what = 1) of random direction pairs drawn with
 * ``seed`` beforehand, one thread; the result is folded into *checksum so no call is elided. */
int fl_time(const fl_model* m, int what, long n, unsigned seed, double* seconds, double* checksum);
/* Seconds to build a model (median of ``repeats`` constructions). */
int fl_time_build(const char* model, double eta, double beta, double alpha, const double* mu_a, const char* options,
                  int single, int repeats, double* seconds, char* err, int err_len);

#ifdef __cplusplus
}
#endif
#endif
