// The welcome's thresholds (T2: 15°, 1.2): θ and g of a real move p and a virtual move v, and
// whether the redirection needs a reset, under both translation rules (docs/design.md §2).
using System;
using NUnit.Framework;

namespace Pihr.Tests
{
    [TestFixture]
    public class ThresholdsTests
    {
        private static Thresholds T2(string rule)
        {
            return new Thresholds { AngularDeg = 15.0, Translation = 1.2, Name = "T2", TranslationRule = rule };
        }

        private static void AssertNear(double want, double got, string what)
        {
            if (double.IsInfinity(want))
                Assert.AreEqual(want, got, what);
            else
                Assert.AreEqual(want, got, 1e-9, what);
        }

        private static void Check(Vec3 p, Vec3 v, double theta, double gOneSided, double gTwoSided,
                                  bool resetOneSided, bool resetTwoSided)
        {
            string what = "p " + p + ", v " + v;
            double theta1, g1, theta2, g2;
            Thresholds one = T2(Thresholds.OneSided), two = T2(Thresholds.TwoSided);
            one.Gains(p, v, out theta1, out g1);
            two.Gains(p, v, out theta2, out g2);
            AssertNear(theta, theta1, what + ": θ, one-sided");
            AssertNear(theta, theta2, what + ": θ, two-sided");
            AssertNear(gOneSided, g1, what + ": g, one-sided");
            AssertNear(gTwoSided, g2, what + ": g, two-sided");
            Assert.AreEqual(resetOneSided, one.NeedsReset(p, v), what + ": reset, one-sided");
            Assert.AreEqual(resetTwoSided, two.NeedsReset(p, v), what + ": reset, two-sided");
        }

        // real move, virtual move, θ, g one-sided, g two-sided, reset one-sided, reset two-sided
        [TestCase(1.0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.0, 0.7, 1 / 0.7, false, true)]   // shorter: only two-sided limits it
        [TestCase(1.0, 0.0, 0.0, 1.3, 0.0, 0.0, 0.0, 1.3, 1.3, true, true)]
        [TestCase(1.0, 0.0, 0.0, 1.2, 0.0, 0.0, 0.0, 1.2, 1.2, false, false)]      // on the threshold: no reset
        [TestCase(1.0, 0.0, 5.0, 0.5, 0.0, -2.0, 0.0, 0.5, 2.0, false, true)]      // x, y only
        [TestCase(0.0005, 0.0, 0.0, 0.0, 0.0009, 0.0, 0.0, 1.0, 1.0, false, false)]  // both under 1 mm: no move
        [TestCase(0.0005, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, double.PositiveInfinity, double.PositiveInfinity, true, true)]
        [TestCase(0.5, 0.0, 0.0, 0.0, 0.0009, 0.0, 0.0, double.PositiveInfinity, double.PositiveInfinity, true, true)]
        public void GainsAndResetOfAStraightMove(double px, double py, double pz, double vx, double vy, double vz,
                                                 double theta, double gOneSided, double gTwoSided,
                                                 bool resetOneSided, bool resetTwoSided)
        {
            Check(new Vec3(px, py, pz), new Vec3(vx, vy, vz), theta, gOneSided, gTwoSided, resetOneSided, resetTwoSided);
        }

        // the virtual move turned by an angle (degrees, either way) from a real move of 1 m along x
        [TestCase(20.0, true)]
        [TestCase(-10.0, false)]
        [TestCase(15.5, true)]
        [TestCase(-14.5, false)]
        public void GainsAndResetOfATurnedMove(double degrees, bool reset)
        {
            double a = degrees * Math.PI / 180.0;
            Check(new Vec3(1, 0, 0), new Vec3(Math.Cos(a), Math.Sin(a), 0), Math.Abs(degrees), 1.0, 1.0, reset, reset);
        }

        [Test]
        public void AnUnknownRuleIsRefused()
        {
            double theta, g;
            Thresholds bad = T2("sideways");
            Assert.Throws<InvalidOperationException>(() => bad.Gains(new Vec3(1, 0, 0), new Vec3(1, 0, 0), out theta, out g));
        }
    }
}
