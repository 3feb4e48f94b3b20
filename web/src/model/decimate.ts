// Decimation for plotting: min/max per bucket keeps peaks (a force spike of one sample stays
// visible), unlike picking every n-th sample.

/** Reduce (t, y) to at most 2·buckets points: per bucket of consecutive samples, the minimum
 *  and the maximum in time order. Inputs shorter than 2·buckets are returned as copies. */
export function minMaxDecimate(t: ArrayLike<number>, y: ArrayLike<number>, buckets: number): [number[], number[]] {
  if (t.length !== y.length) throw new RangeError("t and y must have the same length");
  if (!Number.isInteger(buckets) || buckets < 1) throw new RangeError("buckets must be an integer ≥ 1");
  const n = t.length;
  if (n <= 2 * buckets) return [Array.from(t), Array.from(y)];
  const ot: number[] = [];
  const oy: number[] = [];
  for (let b = 0; b < buckets; b++) {
    const lo = Math.floor((b * n) / buckets);
    const hi = Math.floor(((b + 1) * n) / buckets);
    let iMin = lo;
    let iMax = lo;
    for (let i = lo + 1; i < hi; i++) {
      const v = y[i] as number;
      if (v < (y[iMin] as number)) iMin = i;
      if (v > (y[iMax] as number)) iMax = i;
    }
    const [a, c] = iMin <= iMax ? [iMin, iMax] : [iMax, iMin];
    ot.push(t[a] as number);
    oy.push(y[a] as number);
    if (c !== a) {
      ot.push(t[c] as number);
      oy.push(y[c] as number);
    }
  }
  return [ot, oy];
}

/** Absorbed energy E(t) = ∫ F·v dt by the trapezoidal rule over samples (J, with F in N and v
 *  in m/s), summed over axes. Used when the live stream carries no `energy_j` signal. */
export class EnergyIntegrator {
  private lastT = NaN;
  private lastP = 0;
  energyJ = 0;

  /** Add one sample of power p = Σ F_i v_i (W) at time t (s); returns the energy so far. */
  add(t: number, powerW: number): number {
    if (!Number.isFinite(powerW)) return this.energyJ;
    if (Number.isFinite(this.lastT) && t > this.lastT) {
      this.energyJ += 0.5 * (powerW + this.lastP) * (t - this.lastT);
    }
    this.lastT = t;
    this.lastP = powerW;
    return this.energyJ;
  }

  reset(): void {
    this.lastT = NaN;
    this.lastP = 0;
    this.energyJ = 0;
  }
}
